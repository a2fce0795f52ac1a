"""The Python half of the FMU's own binary (bridge.c): what is easier said in Python than in C.

Shipped in the FMU as ``resources/fmu_bridge_helpers.py``. Each copy of the bridge library reads
this file once per process and runs it in a namespace of its own (not imported: two FMUs in one
process, or two builds of one FMU, never share or replace each other's copy in ``sys.modules``).
The bridge calls :func:`load` at the first fmi2Instantiate and :func:`describe` for every Python
exception it reports. Only the standard library is used: this runs before the model's packages
are on ``sys.path``.
"""
from __future__ import annotations

import importlib
import os
import site
import sys
import traceback

# Set on ``sys`` by the first loader that started the interpreter itself (a host without Python),
# so that later FMUs in the same process know the recorded site-packages must be added.
EMBEDDED_FLAG = "_fmu_bridge_embedded"
SLAVE_BASE = "Fmi2Slave"


class StartError(Exception):
    """The model cannot start for a reason its message explains fully (no traceback)."""


def load(resources, site_dirs, started_python, model_identifier, install_hint):
    """The slave class named by ``resources/slavemodule.txt``, its log categories and whether it
    keeps the base class's ``enter_initialization_mode`` (which does nothing: the bridge then
    does not call it).

    The module's deepest subclass of pythonfmu's ``Fmi2Slave`` is the model (pythonfmu's own
    rule). A missing third-party package becomes a :class:`StartError` that says how to install it
    into the Python that runs the FMU."""
    if started_python:
        setattr(sys, EMBEDDED_FLAG, True)
    embedded = getattr(sys, EMBEDDED_FLAG, False)
    if embedded:
        for directory in site_dirs:
            if directory not in sys.path:
                site.addsitedir(directory)
    with open(os.path.join(resources, "slavemodule.txt"), encoding="utf-8") as handle:
        module_name = handle.readline().strip()
    if module_name not in sys.modules and resources not in sys.path:
        sys.path.insert(0, resources)
    try:
        module = importlib.import_module(module_name)
    except ModuleNotFoundError as error:
        missing = (error.name or "").partition(".")[0]
        if not missing or any(os.path.exists(os.path.join(resources, missing + end)) for end in ("", ".py")):
            raise  # the FMU's own code is broken: the traceback says where
        raise StartError(missing_package(model_identifier, missing, error, resources, site_dirs, embedded,
                                         install_hint)) from None
    model = slave_class(module)
    if model is None:
        raise StartError(f"{module_name} (resources/slavemodule.txt) has no subclass of pythonfmu.{SLAVE_BASE}")
    base = next(k for k in model.__mro__ if k.__name__ == SLAVE_BASE)
    kept = getattr(base, "enter_initialization_mode", None)
    inherited = kept is not None and getattr(model, "enter_initialization_mode", None) is kept
    return model, tuple(str(c) for c in (getattr(model, "log_categories", None) or ())), inherited


def slave_class(module):
    """The class of ``module`` deepest below ``Fmi2Slave`` (None if it has none)."""
    best, depth = None, 0
    for value in list(vars(module).values()):
        if isinstance(value, type):
            chain = [k.__name__ for k in value.__mro__]
            if SLAVE_BASE in chain and chain.index(SLAVE_BASE) > depth:
                best, depth = value, chain.index(SLAVE_BASE)
    return best


def requirement_for(resources, missing):
    """The line of ``resources/requirements.txt`` that names the package ``missing`` (its name
    if none does, or there is no such file)."""
    requirement = missing
    try:
        with open(os.path.join(resources, "requirements.txt"), encoding="utf-8") as handle:
            for line in handle:
                line = line.strip()
                name = line
                for mark in "<>=!~;[ ":
                    name = name.split(mark)[0]
                if name and name.lower() == missing.lower():
                    requirement = line
    except OSError:
        pass
    return requirement


def missing_package(model, missing, error, resources, site_dirs, embedded, install_hint):
    """The message for a third-party package the model needs and this Python cannot import."""
    requirement = requirement_for(resources, missing)
    version = sys.version.split()[0]
    if embedded:
        searched = ", ".join(site_dirs) or "no directory"
        python = install_hint or os.path.join(sys.base_prefix, "bin", "python" + version.rpartition(".")[0])
        return (f"{model} needs {missing}, which the Python {version} at {sys.base_prefix} cannot import "
                f"({error}; packages searched in: {searched}); install it with `{python} -m pip install "
                f"'{requirement}'`, or point ENGINE_MOUNT_PYTHON_PATH at a site-packages directory that has it")
    return (f"{model} needs {missing}, which this process's Python {version} ({sys.executable}) cannot import "
            f"({error}); install it with `{sys.executable} -m pip install '{requirement}'`")


def describe(error):
    """The text the bridge logs for an exception: a StartError's message alone, otherwise the
    exception and its traceback."""
    if isinstance(error, StartError):
        return str(error)
    text = "".join(traceback.format_exception_only(type(error), error)).strip()
    stack = "".join(traceback.format_tb(error.__traceback__)).rstrip()
    return text + ("\nTraceback (most recent call last):\n" + stack if stack else "")
