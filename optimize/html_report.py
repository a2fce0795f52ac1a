"""``report.html``: one self-contained page per result directory (study, run, sweep, campbell,
compare), for a reader with a browser and nothing else.

Self-contained means: every figure is embedded as a ``data:image/png;base64`` URI, the style is
inline, there is no script and no reference to any other file or to the network, so the page can
be mailed or archived on its own. It renders what the result holds: a section whose data the
result does not have is left out with a one-line note saying so, and fields of a results.json
this module does not know are shown generically at the end, so that later fields appear as they
land. Written atomically (optimize.io), after the figures it embeds.
"""
from __future__ import annotations

import base64
import html
import json
import math
import re
from collections.abc import Iterable, Mapping, Sequence
from pathlib import Path

from .io import atomic_write_text

NAME = "report.html"
RPM_PER_RAD_S = 30.0 / math.pi
STYLE = """
body { font-family: system-ui, sans-serif; margin: 2em auto; max-width: 1100px; color: #222; line-height: 1.4; }
h1 { font-size: 1.5em; } h2 { font-size: 1.2em; border-bottom: 1px solid #ccc; margin-top: 1.8em; }
table { border-collapse: collapse; margin: 0.6em 0; font-size: 0.9em; }
th, td { border: 1px solid #ccc; padding: 0.2em 0.6em; text-align: right; }
th { background: #f2f2f2; } td:first-child, th:first-child { text-align: left; }
img { max-width: 100%; border: 1px solid #eee; margin: 0.4em 0; }
.note { color: #666; font-style: italic; } pre { background: #f7f7f7; padding: 0.6em; white-space: pre-wrap; }
"""


def esc(value) -> str:
    return html.escape(str(value), quote=True)


def number(value, digits: int = 6) -> str:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        return esc(value)
    return esc(f"{value:.{digits}g}")


def image(path: str | Path, alt: str) -> str:
    """An <img> holding the PNG at ``path`` as a data URI ('' if the file is absent)."""
    path = Path(path)
    if not path.is_file():
        return ""
    data = base64.b64encode(path.read_bytes()).decode("ascii")
    return f'<figure><img src="data:image/png;base64,{data}" alt="{esc(alt)}"><figcaption>{esc(path.name)}' \
           "</figcaption></figure>"


def table(header: Sequence[str], rows: Iterable[Sequence], raw: bool = False) -> str:
    """An HTML table; cells are escaped (numbers to 6 significant digits) unless ``raw``."""
    cell = (lambda v: str(v)) if raw else number
    head = "".join(f"<th>{esc(h)}</th>" for h in header)
    body = "".join("<tr>" + "".join(f"<td>{cell(v)}</td>" for v in row) + "</tr>" for row in rows)
    return f"<table><thead><tr>{head}</tr></thead><tbody>{body}</tbody></table>"


def note(text: str) -> str:
    return f'<p class="note">{esc(text)}</p>'


SCALAR = (str, int, float, bool, type(None))


def _flat(record: Mapping) -> dict:
    """One level of nested mappings as 'outer inner' keys (a mode's energy per coordinate)."""
    out = {}
    for key, value in record.items():
        if isinstance(value, Mapping) and all(isinstance(v, SCALAR) for v in value.values()):
            out.update({f"{key} {k}": v for k, v in value.items()})
        else:
            out[key] = value
    return out


def generic(value) -> str:
    """Any JSON value as HTML: a mapping as a two-column table of its scalars followed by its other
    fields, each under its name; a list of mappings as one table over their keys (nested mappings
    flattened one level); scalars as text; anything else as indented JSON."""
    if isinstance(value, Mapping):
        scalars = {k: v for k, v in value.items() if isinstance(v, SCALAR)}
        parts = [table(["name", "value"], scalars.items())] if scalars else []
        parts += [f"<h3>{esc(k)}</h3>{generic(v)}" for k, v in value.items() if k not in scalars]
        return "\n".join(parts)
    if isinstance(value, list) and value and all(isinstance(v, Mapping) for v in value):
        rows = [_flat(v) for v in value]
        if all(isinstance(x, SCALAR) for r in rows for x in r.values()):
            keys = list(dict.fromkeys(k for r in rows for k in r))
            return table(keys, [[r.get(k, "") for k in keys] for r in rows])
    if isinstance(value, SCALAR):
        return f"<p>{number(value)}</p>"
    return f"<pre>{esc(json.dumps(value, indent=1, default=str))}</pre>"


_TABLE_RULE = re.compile(r"^\|(\s*:?-+:?\s*\|)+\s*$")


def markdown(text: str) -> str:
    """The Markdown the project's own tables are written in (table2.md, comparison.md): headings,
    pipe tables, bullets and paragraphs, with **bold**; enough for those files, not a general
    Markdown renderer."""
    out, rows, items = [], [], []

    def inline(s: str) -> str:
        return re.sub(r"\*\*(.+?)\*\*", r"<b>\1</b>", esc(s))

    def flush():
        if rows:
            cells = [[inline(c.strip()) for c in r.strip().strip("|").split("|")] for r in rows]
            head = "".join(f"<th>{c}</th>" for c in cells[0])
            body = "".join("<tr>" + "".join(f"<td>{c}</td>" for c in r) + "</tr>" for r in cells[1:])
            out.append(f"<table><thead><tr>{head}</tr></thead><tbody>{body}</tbody></table>")
            rows.clear()
        if items:
            out.append("<ul>" + "".join(f"<li>{inline(i)}</li>" for i in items) + "</ul>")
            items.clear()

    for line in text.splitlines():
        if line.startswith("|"):
            if not _TABLE_RULE.match(line):
                rows.append(line)
            continue
        flush()
        if line.startswith("#"):
            level = min(len(line) - len(line.lstrip("#")) + 1, 4)
            out.append(f"<h{level}>{inline(line.lstrip('#').strip())}</h{level}>")
        elif line.startswith("- "):
            items.append(line[2:])
        elif line.strip():
            out.append(f"<p>{inline(line)}</p>")
    flush()
    return "\n".join(out)


def page(title: str, sections: Sequence[tuple[str, str | None, str]]) -> str:
    """The whole page: ``sections`` are (heading, HTML body or None, note when None)."""
    parts = [f"<h1>{esc(title)}</h1>"]
    for heading, body, absent in sections:
        parts.append(f"<h2>{esc(heading)}</h2>")
        parts.append(body if body is not None else note(absent))
    return ("<!DOCTYPE html>\n<html lang=\"en\"><head><meta charset=\"utf-8\">"
            f"<title>{esc(title)}</title><style>{STYLE}</style></head><body>\n"
            + "\n".join(parts) + "\n</body></html>\n")


def write(out: str | Path, title: str, sections: Sequence[tuple[str, str | None, str]]) -> Path:
    path = Path(out) / NAME
    atomic_write_text(path, page(title, sections))
    return path


# -- shared sections ---------------------------------------------------------------------------------
def engine_section(fixed: Mapping, preset: str | None, fmu_sha256: str | None = None) -> tuple[str, str, str]:
    parts = [f"<p>Preset: <b>{esc(preset)}</b> (its values, then the --set overrides below).</p>" if preset else
             note("No preset recorded: the FMU's defaults (the paper formulation, docs/model.md) with the "
                  "--set overrides below.")]
    parts.append(table(["--set override", "value"], fixed.items()) if fixed else note("No --set overrides."))
    if fmu_sha256:
        parts.append(f"<p>FMU sha256: <code>{esc(fmu_sha256)}</code></p>")
    return "Engine and preset", "\n".join(parts), ""


def modes_section(modes, crossings: Sequence[Mapping] | None = None) -> tuple[str, str | None, str]:
    """The mode table: a list of frequencies [Hz], or records as the FMU's modal outputs give them."""
    absent = "No mode table in this result."
    if not modes:
        return "Rigid-body modes", None, absent
    if isinstance(modes, Mapping):  # a modal table: {"coordinates": [...], "modes": [records]}
        modes = modes.get("modes") or [modes]
    if all(isinstance(m, (int, float)) for m in modes):
        body = table(["mode", "frequency [Hz]", "order 1 meets it at [rpm]", "order 2 at [rpm]"],
                     [[k + 1, f, 60.0 * f, 30.0 * f] for k, f in enumerate(modes)])
    else:
        body = generic(list(modes))
    if crossings:
        body += "<p>Crossings of the orders shown with the modes, inside the speed range (rpm = 60 f / k):</p>"
        body += table(["order", "mode", "frequency [Hz]", "speed [rpm]"],
                      [[c["order"], c["mode"], c["frequency_hz"], c["speed_rpm"]] for c in crossings])
    return "Rigid-body modes", body, absent


def figures_section(heading: str, out: Path, names: Iterable[str], absent: str) -> tuple[str, str | None, str]:
    body = "".join(image(out / name, name) for name in names)
    return heading, body or None, absent


# -- sweep, campbell, compare ------------------------------------------------------------------------
def designs_section(designs: Mapping, study: Mapping | None) -> tuple[str, str, str]:
    rows = [[label, ", ".join(f"{m:.4g}" for m in d.get("balancer_mass", [])),
             ", ".join(f"{a:.4g}" for a in d.get("balancer_lead_angle", []))] for label, d in designs.items()]
    body = table(["design", "balancer masses [kg]", "lead angles [deg]"], rows, raw=True)
    if study:
        where = ", ".join(f"{k} {study[k]}" for k in ("run", "crossover", "mutation", "objective") if k in study)
        body += note(f"'design' is the best found of the study given with --design ({where}).")
    return "Designs", body, ""


def write_sweep_report(out: str | Path, metadata: Mapping) -> Path:
    """report.html of ``engine-mount sweep`` (from sweep.json's content and sweep.png)."""
    out = Path(out)
    omega = metadata["omega_rad_s"]
    natural = [w / (2.0 * math.pi) for w in metadata.get("undamped_natural_frequencies_rad_s") or []]
    orders = metadata.get("resonance_orders") or []
    crossings = [{"order": k, "mode": m + 1, "frequency_hz": f, "speed_rpm": 60.0 * f / k}
                 for k in orders for m, f in enumerate(natural)
                 if omega["low"] * RPM_PER_RAD_S <= 60.0 * f / k <= omega["high"] * RPM_PER_RAD_S]
    sections = [
        engine_section(metadata.get("fixed_parameters") or {}, metadata.get("preset"), metadata.get("fmu_sha256")),
        ("Speeds", f"<p>{omega['count']} speeds from {omega['low'] * RPM_PER_RAD_S:.0f} to "
                   f"{omega['high'] * RPM_PER_RAD_S:.0f} rpm ({omega['low']:g} to {omega['high']:g} rad/s); "
                   f"{esc(metadata.get('evaluation', ''))}.</p>", ""),
        designs_section(metadata.get("designs") or {}, metadata.get("study_design")),
        figures_section("Steady-state peaks against engine speed", out, ["sweep.png"], "sweep.png is missing."),
        modes_section(natural, crossings),
        ("Data", "<p>Every value of the figure is in sweep.csv (rad/s and rpm per row), the settings in "
                 "sweep.json.</p>", ""),
    ]
    return write(out, "Steady-state sweep of EngineMount.fmu", sections)


def write_campbell_report(out: str | Path, metadata: Mapping, summary: str, figures: Sequence[str]) -> Path:
    """report.html of ``engine-mount campbell`` (campbell.json's content, its figures and summary)."""
    out = Path(out)
    omega, rpm = metadata["omega_rad_s"], metadata["speed_rpm"]
    sections = [
        engine_section(metadata.get("fixed_parameters") or {}, metadata.get("preset"), metadata.get("fmu_sha256")),
        ("Speeds and orders", f"<p>{omega['count']} speeds from {rpm['low']:.0f} to {rpm['high']:.0f} rpm "
                              f"({omega['low']:g} to {omega['high']:g} rad/s). Orders shown: "
                              f"{esc(', '.join(f'{o:g}' for o in metadata['orders']))} "
                              f"({esc(metadata.get('orders_rule', ''))}).</p>", ""),
        designs_section(metadata.get("designs") or {}, metadata.get("study_design")),
        figures_section("Order tracks and Campbell diagram", out, figures, "The figures are missing."),
        modes_section(metadata.get("modes_hz"), metadata.get("crossings")),
        ("Largest amplitudes", f"<pre>{esc(summary)}</pre><p>Every amplitude per speed, design, order, mount and "
                               "direction is in campbell.csv (rpm and rad/s per row).</p>", ""),
    ]
    return write(out, "Order tracking over engine speed (Campbell) of EngineMount.fmu", sections)


def write_comparison_report(out: str | Path, results: Mapping, comparison_markdown: str) -> Path:
    """report.html of ``engine-mount compare``: the comparison figure and comparison.md's tables."""
    out = Path(out)
    settings = results.get("settings") or {}
    sections = [
        engine_section(settings.get("fixed_parameters") or {}, settings.get("preset") or results.get("preset"),
                       settings.get("fmu_sha256")),
        figures_section("Best value against the budget", out, ["comparison.png"], "comparison.png is missing."),
        ("Tables", markdown(comparison_markdown), ""),
    ]
    return write(out, "Optimiser comparison on EngineMount.fmu", sections)
