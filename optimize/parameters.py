"""The parameter table as records, for ``engine-mount parameters`` and the docs: the physics'
one table (fmu_src/parameters.py), the same the FMU registers its variables from and checks
every value against. The physics is imported when the table is asked for, so that a command
that does not list parameters does not pay for it."""
from __future__ import annotations

from collections.abc import Mapping


def rows() -> list[dict]:
    """One record per parameter, then the input omega."""
    from fmu_src import parameters, simulation

    out = []
    for spec in parameters.PARAMETERS:
        out.append(
            {
                "name": spec.name,
                "kind": {float: "Real", bool: "Boolean", str: "String", int: "Integer"}[spec.kind],
                "unit": spec.unit,
                "default": spec.default,
                "allowed": spec.allowed_text(),
                "tunable": spec.tunable,
                "design_variable": spec.design,
                "description": spec.description,
            }
        )
    unit, description = simulation.OMEGA_INPUT
    out.append({"name": "omega", "kind": "Real (input)", "unit": unit, "default": parameters.OMEGA_START,
                "allowed": "a finite engine speed >= 0 rad/s (0 = engine stopped)", "tunable": True,
                "design_variable": False, "description": description + "; --set omega=W sets its start value"})
    return out


def with_preset(records: list[dict], name: str, values: Mapping, keep_all: bool = False) -> list[dict]:
    """The records with preset ``name``'s ``values`` as their defaults (marked ``preset``): only the
    parameters the preset sets, unless ``keep_all``. ValueError for a preset value the model lacks."""
    unknown = sorted(set(values) - {record["name"] for record in records})
    if unknown:
        raise ValueError(f"--preset {name} sets {', '.join(unknown)}, which this model does not have")
    out = []
    for record in records:
        if record["name"] in values:
            record = {**record, "default": values[record["name"]], "preset": name}
        elif not keep_all:
            continue
        out.append(record)
    return out
