"""Presets: named sets of FMU parameter values, shipped as JSON files beside this module.

A preset is data, not code: ``NAME.json`` holds ``name``, ``description`` and ``parameters``
(FMU parameter name -> value), so a user of another FMI tool can read it (docs/inline_four.md
lists them too). Every command that takes ``--set`` takes ``--preset NAME``; ``--set`` wins.
"""
from __future__ import annotations

import json
from dataclasses import dataclass
from importlib import resources
from typing import Any

DEFAULT_PRESET = "paper"


class PresetError(ValueError):
    """An unknown preset, or a preset file that is not a preset."""


@dataclass(frozen=True)
class Preset:
    name: str
    description: str
    parameters: dict[str, Any]


def names() -> list[str]:
    """The presets shipped with this installation, sorted."""
    return sorted(entry.name[:-len(".json")] for entry in resources.files(__name__).iterdir()
                  if entry.name.endswith(".json"))


def load(name: str) -> Preset:
    """The preset ``name`` (PresetError naming the presets there are)."""
    available = names()
    if name not in available:
        raise PresetError(f"unknown preset {name!r}; the presets are {', '.join(available)}")
    data = json.loads(resources.files(__name__).joinpath(f"{name}.json").read_text(encoding="utf-8"))
    parameters = data.get("parameters") if isinstance(data, dict) else None
    if not isinstance(parameters, dict) or data.get("name") != name:
        raise PresetError(f"preset file {name}.json is not a preset (it needs name {name!r} and parameters)")
    return Preset(name, str(data.get("description", "")), dict(parameters))
