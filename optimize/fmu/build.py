"""Build EngineMount.fmu (FMI 2.0 co-simulation) from the physics package with pythonfmu.

    engine-mount build-fmu [--output PATH]   # or, in a checkout: python build_fmu.py
    engine-mount build-fmu --binary stock    # pythonfmu's binary on Linux too (no compiler needed)
    engine-mount build-fmu --reference-results dist/EngineMount_ref.csv

pythonfmu packs the slave and its Python sources; the build then completes the
modelDescription.xml that pythonfmu leaves partial: a unit on every Real with UnitDefinitions,
``min``/``max`` where a parameter's range is closed, ModelStructure/InitialUnknowns, the design
space (bounds and periodicity of the design variables, in the tool's VendorAnnotations, read by
:mod:`optimize.fmu.description`), the project's version, and a deterministic GUID derived from
the sources. The physics
package is renamed inside the FMU (``engine_mount_physics_<hash>``) so that it cannot collide
with a module that a Python host (fmpy, libcosimpy) has already imported, or with another
build of this FMU loaded in the same process.

On Linux the FMU gets its own binary (fmu_src/native/, compiled with the machine's C
compiler against this interpreter's headers): binaries/linux64/EngineMount.so and
EngineMount_bridge.so, and resources/python-environment.txt, which records this interpreter
(libpython, home, site-packages) for hosts without Python. Without a compiler or Python headers
it falls back to pythonfmu's stock binary, with a warning. win64 keeps pythonfmu's DLL.
docs/fmi-tools.md explains both.
"""
from __future__ import annotations

import hashlib
import math
import os
import shlex
import shutil
import subprocess
import sys
import sysconfig
import tempfile
import uuid
import warnings
import xml.etree.ElementTree as ET
import zipfile
from dataclasses import dataclass
from pathlib import Path

import fmu_src

from .. import __version__
from ..io import atomic_write_bytes
from .description import MODEL_IDENTIFIER, TOOL_NAME
from .native_host import find_compiler, fmi_headers, python_embedding

SOURCE = Path(fmu_src.__file__).resolve().parent  # the physics package, installed or in a checkout
PHYSICS_MODULES = ("__init__", "parameters", "pressure", "mounts", "forces", "rk4", "peak", "model", "simulation")
NATIVE_SOURCE = SOURCE / "native"
NATIVE_FILES = ("loader.c", "loader3.c", "bridge.c", "fmu_bridge.h", "fmu_bridge_helpers.py", "peak.c")
# fmu_src._peak in the FMU (the same flags as setup.py: no fused multiply-add, so its doubles are
# those of the numpy fallback); limited API, so one file serves every CPython from 3.11
PEAK_KERNEL = "_peak.abi3.so"
PEAK_FLAGS = ("-O3", "-ffp-contract=off", "-fno-math-errno", "-DPy_LIMITED_API=0x030B0000")
FMI_VERSIONS = (2, 3)
# where each FMI version puts the Linux binary (FMI 3.0 names platforms <arch>-<os>)
LINUX_BINARIES = {2: "binaries/linux64", 3: "binaries/x86_64-linux"}
BRIDGE_HELPERS = "resources/fmu_bridge_helpers.py"  # the bridge's Python half, run by bridge.c
PYTHON_ENVIRONMENT = "resources/python-environment.txt"  # read by the loader (loader.c)
BINARY_CHOICES = ("auto", "native", "stock")
# What the FMU's Python code imports: shipped as resources/requirements.txt for `pythonfmu deploy`.
REQUIREMENTS = "numpy>=1.26,<3\n"  # the physics needs no scipy (docs/performance.md, start-up)

# SI base-unit exponents (and factor) of every unit the FMU uses.
UNITS = {
    "m": {"m": 1},
    "kg": {"kg": 1},
    "s": {"s": 1},
    "N": {"kg": 1, "m": 1, "s": -2},
    "N/m": {"kg": 1, "s": -2},
    "N.s/m": {"kg": 1, "s": -1},
    "Pa": {"kg": 1, "m": -1, "s": -2},
    "kg.m2": {"kg": 1, "m": 2},
    "kg.m": {"kg": 1, "m": 1},
    "rad": {"rad": 1},
    "rad/s": {"rad": 1, "s": -1},
    "Hz": {"s": -1},
    "deg": {"rad": 1, "factor": math.pi / 180.0},
    "1": {},
}

def variable_units() -> dict[str, str]:
    from fmu_src import parameters, simulation

    units = {spec.name: spec.unit for spec in parameters.PARAMETERS if spec.kind is float}
    units["omega"] = simulation.OMEGA_INPUT[0]
    units.update({name: unit for name, (unit, _) in simulation.OUTPUTS.items()})
    return units


def source_digest() -> str:
    import pythonfmu

    digest = hashlib.sha256(pythonfmu.__version__.encode())
    for name in PHYSICS_MODULES + ("EngineMount",):
        digest.update((SOURCE / f"{name}.py").read_bytes())
    for name in NATIVE_FILES:
        digest.update((NATIVE_SOURCE / name).read_bytes())
    digest.update(REQUIREMENTS.encode())
    digest.update(ENTRY_MODULE.encode())
    digest.update(__version__.encode())
    digest.update(Path(__file__).read_bytes())  # how the archive is completed is part of the FMU too
    return digest.hexdigest()


# pythonfmu loads this module; {package} is the renamed physics package. pythonfmu 0.7 executes
# it again on every fmi2Instantiate and then releases one reference too many to its namespace
# (without the balancing list below, instantiation fails within 20 cycles); keeping the module
# this small makes the repeated execution create nothing else (0.2 KiB per instantiation).
ENTRY_MODULE = '''"""pythonfmu entry module of EngineMount.fmu (written by optimize/fmu/build.py): the slave class
lives in the physics package beside it. The list holds one reference to this namespace per
execution, balancing the one pythonfmu 0.7 releases too many on every fmi2Instantiate."""
from {package}.EngineMount import EngineMount

_namespace = globals()
_namespace.setdefault("_references", []).append(_namespace)
'''


def stage_sources(directory: Path, digest: str) -> tuple[Path, Path]:
    """Copy the physics package (slave included) under a build-unique name and write the entry
    module pythonfmu loads; return (entry module, package)."""
    package_name = f"engine_mount_physics_{digest[:12]}"
    package = directory / package_name
    package.mkdir()
    for name in PHYSICS_MODULES + ("EngineMount",):
        shutil.copy2(SOURCE / f"{name}.py", package / f"{name}.py")
    script = directory / f"engine_mount_slave_{digest[:12]}.py"
    script.write_text(ENTRY_MODULE.format(package=package_name), encoding="utf-8")
    (directory / "requirements.txt").write_text(REQUIREMENTS, encoding="utf-8")
    return script, package


def guid_for(digest: str) -> str:
    """The FMU's GUID: a function of its sources, so the same sources give the same GUID."""
    return "{" + str(uuid.uuid5(uuid.NAMESPACE_URL, f"engine-mount-aca/{digest}")) + "}"


def _closed_bounds(spec) -> dict[str, str]:
    """FMI ``min``/``max`` (inclusive) for the closed ends of a parameter's range; an open end
    (a strictly positive quantity) has none, the FMU's own check then names the rule."""
    bounds = {}
    if spec.minimum is not None and not spec.exclusive_minimum:
        bounds["min"] = repr(float(spec.minimum))
    if spec.maximum is not None and not spec.exclusive_maximum:
        bounds["max"] = repr(float(spec.maximum))
    return bounds


def design_annotations() -> ET.Element:
    """VendorAnnotations with the design space: each design variable's bounds and whether it is
    periodic (a lead angle lives on [0, 360) deg), in the optimiser's order.

    ``DesignVariables`` lists the default design space (the paper's eight crank balancer
    variables); its ``DesignGroups`` every group a design space can be made of (``--design-space``)."""
    from fmu_src import parameters

    def variable(parent: ET.Element, spec) -> None:
        periodic = spec.period is not None
        lower = 0.0 if periodic else spec.minimum
        upper = spec.period if periodic else spec.maximum
        ET.SubElement(parent, "Variable", name=spec.name, lower=repr(float(lower)), upper=repr(float(upper)),
                      periodic="true" if periodic else "false")

    annotations = ET.Element("VendorAnnotations")
    tool = ET.SubElement(annotations, "Tool", name=TOOL_NAME)
    design = ET.SubElement(tool, "DesignVariables")
    for group in parameters.DEFAULT_DESIGN_GROUPS:
        for name in parameters.DESIGN_GROUPS[group]:
            variable(design, parameters.SPECS[name])
    # inside DesignVariables: the FMI schema allows one element per Tool
    groups = ET.SubElement(design, "DesignGroups", default=",".join(parameters.DEFAULT_DESIGN_GROUPS))
    for group, names in parameters.DESIGN_GROUPS.items():
        element = ET.SubElement(groups, "Group", name=group)
        for name in names:
            variable(element, parameters.SPECS[name])
    return annotations


def complete_model_description(xml_bytes: bytes, digest: str) -> bytes:
    """Add what pythonfmu omits: units, UnitDefinitions, closed ranges, InitialUnknowns, the design
    space, the project's version, a stable GUID."""
    from fmu_src import parameters

    root = ET.fromstring(xml_bytes)
    root.set("guid", guid_for(digest))
    root.set("version", __version__)
    # optional in FMI 2.0; the build time would make every build differ (the GUID names the sources)
    root.attrib.pop("generationDateAndTime", None)
    units = variable_units()
    variables = root.find("ModelVariables")
    used = set()
    outputs = []
    for index, variable in enumerate(variables.findall("ScalarVariable"), start=1):
        real = variable.find("Real")
        if real is not None:
            unit = units[variable.get("name")]
            real.set("unit", unit)
            used.add(unit)
            spec = parameters.SPECS.get(variable.get("name"))
            if spec is not None:
                for key, value in _closed_bounds(spec).items():
                    real.set(key, value)
        if variable.get("causality") == "output":
            outputs.append(index)

    definitions = ET.Element("UnitDefinitions")
    for name in [u for u in UNITS if u in used]:
        unit = ET.SubElement(definitions, "Unit", name=name)
        exponents = dict(UNITS[name])
        factor = exponents.pop("factor", None)
        base = ET.SubElement(unit, "BaseUnit", {k: str(v) for k, v in exponents.items()})
        if factor is not None:
            base.set("factor", repr(factor))
    position = list(root).index(root.find("CoSimulation")) + 1
    root.insert(position, definitions)
    # schema order: ..., LogCategories, DefaultExperiment, VendorAnnotations, ModelVariables
    root.insert(list(root).index(variables), design_annotations())

    structure = root.find("ModelStructure")
    for child in list(structure):
        structure.remove(child)
    outputs_node = ET.SubElement(structure, "Outputs")
    initial_node = ET.SubElement(structure, "InitialUnknowns")
    for index in outputs:
        # At a communication point the outputs depend on the state only (omega acts during steps).
        ET.SubElement(outputs_node, "Unknown", index=str(index), dependencies="")
        ET.SubElement(initial_node, "Unknown", index=str(index))
    ET.indent(root)
    return b'<?xml version="1.0" encoding="UTF-8"?>\n' + ET.tostring(root, encoding="utf-8")


FMI3_TYPES = {"Real": "Float64", "Integer": "Int32", "Boolean": "Boolean", "String": "String"}

# The FMI 3.0 arrays over the mount vectors: [mount, axis], row i = mount i, columns x, y, z, each
# element the scalar variable of that mount and axis (``{mount}``, ``{axis}`` in the pattern).
MOUNTS, AXES = (1, 2, 3), ("x", "y", "z")
FMI3_ARRAYS = (
    ("mount_position", "mount_{mount}_{axis}", "Positions of the mounts from the block's centre of mass"),
    ("mount_stiffness", "mount_{mount}_k{axis}", "Stiffnesses of the mounts (Table 1)"),
    ("mount_damping", "mount_{mount}_c{axis}", "Viscous damping of the mounts added to their loss-factor damping"),
    ("mount_displacement", "mount_{mount}_displacement_{axis}", "Deflections of the mounts"),
    ("mount_force", "mount_{mount}_force_{axis}", "Forces of the mounts on the chassis (k u + c u')"),
    ("mount_dynamic_displacement", "mount_{mount}_dynamic_displacement_{axis}",
     "Deflections of the mounts about their static deflections at the current speed (u - u_static)"),
)


@dataclass(frozen=True)
class Fmi3Array:
    name: str
    value_reference: int
    elements: tuple[str, ...]             # the scalar variables, row-major
    element_references: tuple[int, ...]
    description: str


@dataclass(frozen=True)
class Fmi3Layout:
    """What the FMI 3.0 twin adds to the FMI 2.0 variables (whose value references it keeps): the
    independent variable ``time`` at the next free value reference, then the arrays."""
    time_reference: int
    arrays: tuple[Fmi3Array, ...]


def fmi3_layout(fmi2_xml: bytes) -> Fmi3Layout:
    scalars = {v.get("name"): v for v in ET.fromstring(fmi2_xml).find("ModelVariables").findall("ScalarVariable")}
    references = {name: int(v.get("valueReference")) for name, v in scalars.items()}
    time_reference = max(references.values()) + 1
    arrays = []
    for offset, (name, pattern, description) in enumerate(FMI3_ARRAYS, start=1):
        elements = tuple(pattern.format(mount=m, axis=a) for m in MOUNTS for a in AXES)
        missing = [e for e in elements if e not in scalars]
        if missing:
            raise ValueError(f"the FMI 3.0 array {name} needs the scalar variables {', '.join(missing)}")
        for key in ("causality", "variability", "initial"):
            if len({scalars[e].get(key) for e in elements}) != 1:
                raise ValueError(f"the elements of the FMI 3.0 array {name} differ in {key}")
        for key in ("unit", "min", "max"):
            if len({scalars[e][0].get(key) for e in elements}) != 1:
                raise ValueError(f"the elements of the FMI 3.0 array {name} differ in {key}")
        arrays.append(Fmi3Array(name, time_reference + offset, elements, tuple(references[e] for e in elements),
                                f"{description}, [mount, axis]: row i is mount i, columns x, y, z; element [i, j] "
                                f"is {pattern.format(mount='i', axis='<j>')}"))
    return Fmi3Layout(time_reference, tuple(arrays))


def fmi3_loader_header(layout: Fmi3Layout) -> str:
    """fmu3_variables.h, compiled into loader3.c: where the independent variable and the arrays are,
    and the scalar value references each array stands for."""
    lines = ["/* Written by optimize/fmu/build.py from the FMI 3.0 model description: the variables that the",
             " * FMI 2.0 slave does not have. */",
             f"#define FMU3_TIME_VR {layout.time_reference}u",
             f"#define FMU3_LAST_VR {max([layout.time_reference] + [a.value_reference for a in layout.arrays])}u"]
    for k, array in enumerate(layout.arrays):
        lines.append(f"static const fmi3ValueReference FMU3_ELEMENTS_{k}[] = "
                     f"{{{', '.join(map(str, array.element_references))}}};")
    lines.append("static const Array3 FMU3_ARRAYS[] = {")
    lines += [f'    {{{a.value_reference}u, "{a.name}", {len(a.elements)}, FMU3_ELEMENTS_{k}}},'
              for k, a in enumerate(layout.arrays)]
    lines += ["};", f"#define FMU3_N_ARRAYS {len(layout.arrays)}"]
    return "\n".join(lines) + "\n"


def fmi3_model_description(fmi2_xml: bytes) -> bytes:
    """The FMI 3.0 model description of a completed FMI 2.0 one: the same variables (value
    references, causality, variability, units, ranges, start values, descriptions), units, log
    categories, default experiment and design space (FMI 3.0 Annotations), the GUID as the
    instantiation token; then the independent variable ``time`` and the arrays of
    :func:`fmi3_layout` (the mount vectors as [3, 3] Float64 arrays)."""
    layout = fmi3_layout(fmi2_xml)
    old = ET.fromstring(fmi2_xml)
    attributes = {"fmiVersion": "3.0", "instantiationToken": old.get("guid")}
    for key in ("modelName", "description", "author", "version", "copyright", "license", "generationTool"):
        if old.get(key) is not None:
            attributes[key] = old.get(key)
    attributes["variableNamingConvention"] = old.get("variableNamingConvention", "flat")
    root = ET.Element("fmiModelDescription", attributes)
    cs = old.find("CoSimulation")
    ET.SubElement(root, "CoSimulation", modelIdentifier=cs.get("modelIdentifier"), needsExecutionTool="false",
                  canHandleVariableCommunicationStepSize="true", canGetAndSetFMUState="true",
                  canSerializeFMUState="true", hasEventMode="false")
    for tag in ("UnitDefinitions", "LogCategories", "DefaultExperiment"):
        if old.find(tag) is not None:
            root.append(old.find(tag))
    variables = ET.SubElement(root, "ModelVariables")
    references = []
    for scalar in old.find("ModelVariables").findall("ScalarVariable"):
        kind = scalar[0]
        references.append(scalar.get("valueReference"))
        element = ET.SubElement(variables, FMI3_TYPES[kind.tag], name=scalar.get("name"),
                                valueReference=scalar.get("valueReference"))
        for key in ("description", "causality", "variability", "initial"):
            if scalar.get(key) is not None:
                element.set(key, scalar.get(key))
        if kind.tag != "Real" and element.get("variability") == "continuous":
            element.set("variability", "discrete")  # FMI 3.0: only floats are continuous
        for key in ("unit", "min", "max"):
            if kind.get(key) is not None:
                element.set(key, kind.get(key))
        if kind.get("start") is not None:
            if kind.tag == "String":
                ET.SubElement(element, "Start", value=kind.get("start"))
            else:
                element.set("start", kind.get("start"))
    # FMI 3.0 requires one independent variable; the next free value reference, since the slave
    # numbers its variables from 0 and the FMI 2.0 build has none (its time is implicit)
    ET.SubElement(variables, "Float64", name="time", valueReference=str(layout.time_reference),
                  causality="independent", variability="continuous", description="Simulation time", unit="s")
    scalars = {element.get("name"): element for element in variables}
    for array in layout.arrays:
        first = scalars[array.elements[0]]
        element = ET.SubElement(variables, "Float64", name=array.name, valueReference=str(array.value_reference),
                                description=array.description)
        for key in ("causality", "variability", "initial", "unit", "min", "max"):
            if first.get(key) is not None:
                element.set(key, first.get(key))
        if first.get("start") is not None:  # row-major, as the elements
            element.set("start", " ".join(scalars[name].get("start") for name in array.elements))
        for size in (len(MOUNTS), len(AXES)):
            ET.SubElement(element, "Dimension", start=str(size))
    array_outputs = [str(a.value_reference) for a in layout.arrays if scalars[a.elements[0]].get("causality")
                     == "output"]
    structure = ET.SubElement(root, "ModelStructure")
    for tag, new_tag in (("Outputs", "Output"), ("InitialUnknowns", "InitialUnknown")):
        section = old.find("ModelStructure").find(tag)
        for unknown in (list(section) if section is not None else []):
            node = ET.SubElement(structure, new_tag, valueReference=references[int(unknown.get("index")) - 1])
            if unknown.get("dependencies") is not None:
                node.set("dependencies", unknown.get("dependencies"))
        for reference in array_outputs:  # like their elements: the state only
            ET.SubElement(structure, new_tag, valueReference=reference, dependencies="")
    vendor = old.find("VendorAnnotations")
    if vendor is not None:  # FMI 3.0 schema: Annotations come last
        annotations = ET.SubElement(root, "Annotations")
        for tool in vendor.findall("Tool"):
            annotation = ET.SubElement(annotations, "Annotation", type=tool.get("name"))
            annotation.extend(list(tool))
    ET.indent(root)
    return b'<?xml version="1.0" encoding="UTF-8"?>\n' + ET.tostring(root, encoding="utf-8")


# --- the FMU's own Linux binary (fmu_src/native/) ------------------------------------------------
class NativeBinaryUnavailable(RuntimeError):
    """The FMU's own binary cannot be compiled here (not Linux, no compiler, no Python headers)."""


class BinaryWarning(UserWarning):
    """The FMU was built with pythonfmu's stock Linux binary, or records no libpython."""


def canonical_executable() -> Path:
    """This interpreter under one name whatever it was started as (``python``, ``python3.11``, a
    console script's shebang), so that builds from the same environment are the same bytes."""
    versioned = Path(sys.executable).with_name(f"python{sys.version_info.major}.{sys.version_info.minor}")
    return versioned if versioned.exists() else Path(sys.executable)


def python_environment_text(model_identifier: str = MODEL_IDENTIFIER) -> str:
    """resources/python-environment.txt: this interpreter, for hosts without Python (read by loader.c)."""
    embedding = python_embedding()
    if embedding.libpython is None:
        warnings.warn("; ".join(embedding.problems) + ": the FMU will run in hosts that are themselves Python "
                      f"{sys.version_info.major}.{sys.version_info.minor} only", BinaryWarning, stacklevel=3)
    lines = [
        f"# {model_identifier}.fmu: the Python that runs the model in a host without Python (written by the "
        "build, engine-mount build-fmu).",
        "# A host that is itself Python (fmpy, libcosimpy, ...) uses its own interpreter instead. Edit these",
        "# lines, or set ENGINE_MOUNT_PYTHON_LIBRARY, ENGINE_MOUNT_PYTHON_HOME and ENGINE_MOUNT_PYTHON_PATH",
        "# (directories separated by ':'), to use another Python of the same minor version.",
        f"version={embedding.version}",
        f"library={embedding.libpython or ''}",
        f"home={embedding.home}",
        f"executable={canonical_executable()}",
    ] + [f"path={directory}" for directory in embedding.path]
    return "\n".join(lines) + "\n"


def compile_native_binary(directory: Path, guid: str, model_identifier: str = MODEL_IDENTIFIER,
                          fmi_version: int = 2, fmi3_header: str | None = None,
                          package: str | None = None) -> dict[str, bytes]:
    """Compile fmu_src/native/ for this machine and this interpreter: {archive name: content} of
    the two libraries, the peak kernel of the physics package ``package`` if given (resources/
    <package>/_peak.abi3.so) and the environment file of the FMU ``model_identifier`` with ``guid``
    (any pythonfmu FMU works), with the FMI 2.0 entry points (loader.c) or the FMI 3.0 ones
    (loader3.c, ``fmi_version=3``, with ``fmi3_header``: :func:`fmi3_loader_header`) over the same
    bridge. Raises NativeBinaryUnavailable with the reason."""
    if fmi_version == 3 and fmi3_header is None:
        raise ValueError("fmi_version = 3 needs fmi3_header (fmi3_loader_header of the FMI 3.0 layout)")
    if not sys.platform.startswith("linux"):
        raise NativeBinaryUnavailable(f"the FMU's own binary is built on Linux only (this is {sys.platform})")
    compiler = find_compiler()
    if compiler is None:
        raise NativeBinaryUnavailable(f"CC={os.environ['CC']!r} is not a program on PATH" if os.environ.get("CC")
                                      else "no C compiler (gcc, cc or clang) on PATH")
    include = Path(sysconfig.get_paths()["include"])
    if not (include / "Python.h").is_file():
        raise NativeBinaryUnavailable(f"no Python headers: {include / 'Python.h'} does not exist (install this "
                                      "Python's development files, e.g. the python3-dev package)")
    directory.mkdir(parents=True, exist_ok=True)
    loader, bridge = directory / f"{model_identifier}.so", directory / f"{model_identifier}_bridge.so"
    common = [compiler, "-std=c11", "-O2", "-fPIC", "-shared", "-fvisibility=hidden", "-Wall", "-Wno-format-truncation",
              "-I", str(include), "-I", str(fmi_headers())]
    if fmi_version == 3:
        (directory / "fmu3_variables.h").write_text(fmi3_header, encoding="utf-8")
        common += ["-I", str(directory)]
    commands = [
        common + [f'-DFMU_MODEL_IDENTIFIER="{model_identifier}"', f'-DFMU_GUID="{guid}"',
                  str(NATIVE_SOURCE / ("loader3.c" if fmi_version == 3 else "loader.c")), "-o", str(loader),
                  "-ldl", "-lpthread"],
        common + [str(NATIVE_SOURCE / "bridge.c"), "-o", str(bridge)],
    ]
    kernel = directory / PEAK_KERNEL
    if package is not None:
        commands.append([compiler, "-std=c11", *PEAK_FLAGS, "-fPIC", "-shared", "-Wall", "-I", str(include),
                         str(NATIVE_SOURCE / "peak.c"), "-o", str(kernel)])
    for command in commands:
        try:
            result = subprocess.run(command, capture_output=True, text=True, timeout=300)
        except OSError as error:
            raise NativeBinaryUnavailable(f"{compiler} cannot run: {error}") from None
        if result.returncode != 0:
            raise NativeBinaryUnavailable(f"{shlex.join(command)} failed:\n{result.stderr.strip()}")
    binaries = LINUX_BINARIES[fmi_version]
    kernels = {f"resources/{package}/{PEAK_KERNEL}": kernel.read_bytes()} if package is not None else {}
    return {**kernels, f"{binaries}/{loader.name}": loader.read_bytes(),
            f"{binaries}/{bridge.name}": bridge.read_bytes(),
            BRIDGE_HELPERS: (NATIVE_SOURCE / "fmu_bridge_helpers.py").read_bytes(),
            PYTHON_ENVIRONMENT: python_environment_text(model_identifier).encode("utf-8")}


ARCHIVE_DATE = (2020, 1, 1, 0, 0, 0)  # every entry's timestamp: the same sources give the same bytes


def rewrite_fmu(source: Path, target: Path, replacements: dict[str, bytes], transform=None, keep=None) -> None:
    """Copy the FMU archive ``source`` to ``target``, with ``replacements`` ({archive name: content},
    new or replacing) and each entry's content passed through ``transform(name, data)``. The
    entries are sorted and carry one fixed timestamp, so that a rebuild of the same sources with
    the same interpreter is byte for byte the same FMU (``--resume`` compares FMUs by hash)."""
    with zipfile.ZipFile(source) as original:
        entries = {item.filename: (original.read(item.filename), item.external_attr) for item in original.infolist()
                   if not item.is_dir() and (keep is None or keep(item.filename))}
    for name, data in replacements.items():
        entries[name] = (data, (0o755 if name.endswith(".so") else 0o644) << 16)
    with zipfile.ZipFile(target, "w", zipfile.ZIP_DEFLATED) as copy:
        for name in sorted(entries):
            data, attributes = entries[name]
            if transform is not None and name not in replacements:
                data = transform(name, data)
            entry = zipfile.ZipInfo(name, date_time=ARCHIVE_DATE)
            entry.external_attr = attributes or (0o644 << 16)
            entry.compress_type = zipfile.ZIP_DEFLATED
            copy.writestr(entry, data)


def build(output: str | Path, binary: str = "auto", fmi_version: int = 2) -> Path:
    """Build the FMU and write it atomically to ``output``.

    ``binary``: "auto" (the FMU's own Linux binary if it can be compiled here, otherwise
    pythonfmu's stock one with a BinaryWarning), "native" (raise NativeBinaryUnavailable rather
    than fall back) or "stock".

    ``fmi_version=3``: the FMI 3.0 twin (EngineMount3.fmu) of the same slave and physics, with the
    own binary only (loader3.c over the same bridge; docs/fmi-tools.md "FMI 3.0"): the same
    variables, value references, units, ranges and start values, in an FMI 3.0 model description."""
    from pythonfmu import FmuBuilder

    if binary not in BINARY_CHOICES:
        raise ValueError(f"binary = {binary!r}: must be one of {', '.join(BINARY_CHOICES)}")
    if fmi_version not in FMI_VERSIONS:
        raise ValueError(f"fmi_version = {fmi_version!r}: must be one of {', '.join(map(str, FMI_VERSIONS))}")
    if fmi_version == 3 and binary == "stock":
        raise ValueError("binary = 'stock' with fmi_version = 3: the FMI 3.0 build has the FMU's own binary only "
                         "(pythonfmu3's wrapper turns every refusal into fmi3Fatal; docs/fmi-tools.md)")
    output = Path(output).resolve()
    output.parent.mkdir(parents=True, exist_ok=True)
    digest = source_digest()
    with tempfile.TemporaryDirectory(prefix="engine_mount_build_") as temporary:
        temporary = Path(temporary)
        staging = temporary / "src"
        staging.mkdir()
        script, package = stage_sources(staging, digest)
        raw = FmuBuilder.build_FMU(
            script, dest=temporary / "raw" / f"{MODEL_IDENTIFIER}.fmu",
            project_files=[package, staging / "requirements.txt"],
            canGetAndSetFMUstate=True, canSerializeFMUstate=True)
        with zipfile.ZipFile(raw) as archive:
            fmi2_description = complete_model_description(archive.read("modelDescription.xml"), digest)
        replacements = {}
        if binary != "stock":
            try:
                header = fmi3_loader_header(fmi3_layout(fmi2_description)) if fmi_version == 3 else None
                replacements = compile_native_binary(temporary / "native", guid_for(digest), fmi_version=fmi_version,
                                                     fmi3_header=header, package=package.name)
            except NativeBinaryUnavailable as error:
                if binary == "native" or fmi_version == 3:
                    raise
                warnings.warn(f"{error}; {output.name} gets pythonfmu's stock Linux binary instead of its own, so a "
                              "host without Python needs LD_PRELOAD, PYTHONHOME and PYTHONPATH, and refused calls "
                              "answer fmi2Discard or fmi2Fatal (docs/fmi-tools.md)", BinaryWarning, stacklevel=2)
        final = temporary / f"{MODEL_IDENTIFIER}.fmu"
        def description(name, data):
            if name != "modelDescription.xml":
                return data
            return fmi3_model_description(fmi2_description) if fmi_version == 3 else fmi2_description

        # the FMI 3.0 twin has no FMI 2.0 binaries (pythonfmu's win64 DLL is FMI 2.0)
        keep = (lambda name: not name.startswith("binaries/")) if fmi_version == 3 else None
        rewrite_fmu(raw, final, replacements, description, keep)
        for name in [m for m in sys.modules if m == script.stem or m.startswith(package.name)]:
            sys.modules.pop(name, None)  # the staged copies are gone with the temporary directory
        atomic_write_bytes(output, final.read_bytes())
    return output


def write_reference_results(fmu: Path, csv_path: Path) -> None:
    """Simulate the FMU's default experiment and write the outputs in the layout of the FMI
    cross-check repository: ``<name>.csv`` (quoted header, "time" first) and ``<name>.opt``."""
    from .description import ModelInterface
    from .driver import FMUDriver

    interface = ModelInterface.read(fmu)
    step = interface.step_size
    steps = round((interface.stop_time - interface.start_time) / step)
    outputs = interface.outputs()
    with FMUDriver(fmu, instance_name="reference", interface=interface) as driver:
        rows = driver.run(step, steps, outputs, start_time=interface.start_time)
    header = ",".join(f'"{name}"' for name in ("time", *outputs))
    lines = [header] + [",".join(repr(row[name]) for name in ("time", *outputs)) for row in rows]
    csv_path = Path(csv_path)
    csv_path.parent.mkdir(parents=True, exist_ok=True)
    atomic_write_bytes(csv_path, ("\n".join(lines) + "\n").encode("utf-8"))
    options = (f"StartTime, {interface.start_time!r}\nStopTime, {interface.stop_time!r}\n"
               f"StepSize, {step!r}\nRelTol, 1e-06\n")
    atomic_write_bytes(csv_path.with_suffix(".opt"), options.encode("utf-8"))
