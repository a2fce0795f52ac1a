"""Design spaces other than the FMU's declared one: the mount rates as a group, any Real parameter
with ``--vary NAME=LOW:HIGH``, and several groups side by side (``--design-space crank,mounts``).

Everything comes from the model description: the mount rates' defaults (the Table 1 rates the
``mounts`` group scales by [0.5, 8]), whether a parameter may vary, and the declared design space
(the ``crank`` and ``lanchester`` groups the FMU declares). A group of this tool's is a function
of the ModelInterface that returns a DesignSpace; :data:`GROUPS` maps the ``--design-space`` names
to them, so another group is one more entry.

Which parameters may vary. A design variable is set between runs (after fmi2Reset, before
initialisation), where FMI 2.0 lets a master set any parameter, tunable or fixed; a mount rate is
a ``fixed`` parameter because changing it during a run would change the modes and the periodic
orbit mid-cycle. So ``--vary`` takes any Real parameter of causality ``parameter``, and refuses
the rest naming why.
"""
from __future__ import annotations

from collections.abc import Callable, Iterable

import numpy as np

from .description import DesignSpace, FMUError, ModelInterface, read_design_space

MOUNT_RATES = tuple(f"mount_{i}_k{axis}" for i in (1, 2, 3) for axis in "xyz")
# The mounts group: each rate over [0.5, 8] x its default (Table 1). Not the [0.5, 2] first asked
# for: the frequencies go as sqrt(k), so 2x caps Table 1's lowest mode (2.34 Hz) at 3.3 Hz, and no
# design could reach the 6-15 Hz band of real powertrain mounts; 8x puts the uniformly scaled
# modes at 6.6-18.3 Hz (docs/optimization.md, "Mount-system design").
MOUNT_RATE_SCALE = (0.5, 8.0)


class DesignSpaceError(ValueError):
    """A design space that cannot be built; the message names the option and what is allowed."""


def mounts_group(interface: ModelInterface) -> DesignSpace:
    """The nine mount rates over MOUNT_RATE_SCALE x their default (Table 1), starting at the default."""
    start = np.array([float(interface.variables[name].start) for name in MOUNT_RATES])
    low, high = MOUNT_RATE_SCALE
    return DesignSpace(MOUNT_RATES, low * start, high * start, np.zeros(len(MOUNT_RATES), dtype=bool), start)


# the groups this tool makes up from the model description; the FMU declares its own (crank,
# lanchester: DesignGroups in its annotations), which come first, in the FMU's order
GROUPS: dict[str, Callable[[ModelInterface], DesignSpace]] = {"mounts": mounts_group}


def declared_groups(interface: ModelInterface, groups: tuple[str, ...]) -> DesignSpace:
    """The union of groups the FMU declares (crank, lanchester), in the FMU's order."""
    try:
        return read_design_space(interface.path, interface.variables, groups)
    except FMUError as error:
        raise DesignSpaceError(f"--design-space {','.join(groups)}: {error} (or this tool's: "
                               f"{', '.join(GROUPS)})") from None


def combine(spaces: Iterable[DesignSpace]) -> DesignSpace:
    """The spaces side by side, in order; a variable in two of them is refused."""
    spaces = list(spaces)
    names = [n for space in spaces for n in space.names]
    repeated = sorted({n for n in names if names.count(n) > 1})
    if repeated:
        raise DesignSpaceError(f"design variable {repeated[0]} is in two design-space groups")
    return DesignSpace(tuple(names), np.concatenate([s.lower for s in spaces]),
                       np.concatenate([s.upper for s in spaces]), np.concatenate([s.periodic for s in spaces]),
                       np.concatenate([s.unbalanced for s in spaces]))


def parse_vary(text: str) -> tuple[str, float, float]:
    """``NAME=LOW:HIGH`` -> (name, low, high); DesignSpaceError naming the option otherwise."""
    name, separator, bounds = text.partition("=")
    low_text, colon, high_text = bounds.partition(":")
    try:
        if not (separator and colon and name.strip()):
            raise ValueError
        low, high = float(low_text), float(high_text)
    except ValueError:
        raise DesignSpaceError(f"--vary {text!r}: give NAME=LOW:HIGH (e.g. mount_1_kx=2e4:6e4)") from None
    if not (np.isfinite(low) and np.isfinite(high) and low < high):
        raise DesignSpaceError(f"--vary {text!r}: LOW and HIGH must be finite numbers with LOW < HIGH")
    return name.strip(), low, high


def vary(interface: ModelInterface, name: str, low: float, high: float) -> DesignSpace:
    """One Real parameter over [low, high], checked against the FMU's declared range."""
    variable = interface.variables.get(name)
    if variable is None or variable.causality != "parameter" or variable.type != "Real":
        raise DesignSpaceError(f"--vary {name}={low:g}:{high:g}: {name} is not a Real parameter of "
                               f"{interface.model_identifier} (engine-mount parameters lists them)")
    # the range the FMU accepts is its own to check: a value outside it is refused by the FMU with
    # the parameter's name and range, at the first evaluation
    start = float(variable.start)
    return DesignSpace((name,), np.array([low]), np.array([high]), np.array([False]),
                       np.array([min(max(start, low), high)]))


def design_space(interface: ModelInterface, groups: Iterable[str] = ("crank",),
                 varied: Iterable[str] = ()) -> DesignSpace:
    """The design space of ``--design-space G1,G2`` and ``--vary NAME=LOW:HIGH`` (repeatable): the
    groups in order, then each varied parameter; a ``--vary`` of a parameter a group already holds
    replaces that group's range for it."""
    groups = tuple(groups)
    declared = tuple(g for g in groups if g not in GROUPS)
    spaces = [declared_groups(interface, declared)] if declared else []
    spaces += [GROUPS[group](interface) for group in groups if group in GROUPS]
    space = combine(spaces) if spaces else None
    extra = []
    for text in varied:
        name, low, high = parse_vary(text)
        single = vary(interface, name, low, high)
        if space is not None and name in space.names:
            k = space.names.index(name)
            space.lower[k], space.upper[k] = low, high
            space.unbalanced[k] = min(max(space.unbalanced[k], low), high)
        else:
            extra.append(single)
    if space is None and not extra:
        raise DesignSpaceError("--design-space: no design variables (name a group or give --vary)")
    return combine(([space] if space is not None else []) + extra)
