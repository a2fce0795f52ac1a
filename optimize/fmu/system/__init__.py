"""EngineMount in a system of FMUs: a speed source driving its ``omega``, as SSP and OSP.

    build_speed_profile(path)                    SpeedProfile.fmu (SpeedProfile.py, the own binary)
    write_ssp(engine_fmu, speed_fmu, path)       EngineOnMounts.ssp (SystemStructure.ssd, FMUs inside)
    write_osp(engine_fmu, speed_fmu, directory)  OspSystemStructure.xml beside copies of both FMUs
    run_libcosim(structure, stop_time, step)     peaks and last outputs of the engine in libcosim

The system is the smallest one that shows how a host hands a connected input to EngineMount:
the speed arrives from another FMU, not from the host's own start values. docs/fmi-tools.md,
"EngineMount in a system", gives the host-to-host table.
"""
from __future__ import annotations

import hashlib
import shutil
import tempfile
import uuid
import xml.etree.ElementTree as ET
import zipfile
from pathlib import Path

from ...io import atomic_write_bytes

SOURCE = Path(__file__).resolve().parent / "SpeedProfile.py"
SPEED_IDENTIFIER = "SpeedProfile"
SYSTEM_NAME = "EngineOnMounts"
ENGINE, SPEED = "engine", "speed"  # the component (instance) names in both structures
STEP = 0.001  # s: 1,000,000 ns, exact in libcosim's and ecos's integer clocks
PEAKS = ("peak_mount_displacement", "peak_dynamic_mount_displacement", "peak_dynamic_mount_force")
SSD = "http://ssp-standard.org/SSP1/SystemStructureDescription"
SSC = "http://ssp-standard.org/SSP1/SystemStructureCommon"
OSP = "http://opensimulationplatform.com/MSMI/OSPSystemStructure"


def build_speed_profile(output: str | Path) -> Path:
    """SpeedProfile.fmu: pythonfmu packs SpeedProfile.py; the FMU gets the same own Linux binary
    as EngineMount (fmu_src/native/), so it needs no environment in any host either. Its GUID
    is a function of its source, so rebuilding gives the same FMU."""
    from pythonfmu import FmuBuilder

    from ..build import compile_native_binary, rewrite_fmu

    output = Path(output).resolve()
    source = SOURCE.read_bytes()
    guid = "{" + str(uuid.uuid5(uuid.NAMESPACE_URL, "engine-mount-aca/SpeedProfile/"
                                + hashlib.sha256(source).hexdigest())) + "}"
    with tempfile.TemporaryDirectory(prefix="speed_profile_build_") as temporary:
        temporary = Path(temporary)
        script = temporary / SOURCE.name
        script.write_bytes(source)
        raw = FmuBuilder.build_FMU(script, dest=temporary / "raw" / f"{SPEED_IDENTIFIER}.fmu")
        replacements = compile_native_binary(temporary / "native", guid, SPEED_IDENTIFIER)
        final = temporary / f"{SPEED_IDENTIFIER}.fmu"
        rewrite_fmu(raw, final, replacements, lambda name, data: _speed_description(data, guid)
                    if name == "modelDescription.xml" else data)
        output.parent.mkdir(parents=True, exist_ok=True)
        atomic_write_bytes(output, final.read_bytes())
    return output


def _speed_description(xml_bytes: bytes, guid: str) -> bytes:
    """pythonfmu's model description with the fixed GUID, units, and no build time."""
    import importlib.util

    spec = importlib.util.spec_from_file_location("_speed_profile_source", SOURCE)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    root = ET.fromstring(xml_bytes)
    root.set("guid", guid)
    root.attrib.pop("generationDateAndTime", None)
    definitions = ET.Element("UnitDefinitions")
    exponents = {"rad/s": {"rad": "1", "s": "-1"}, "rad/s2": {"rad": "1", "s": "-2"}, "s": {"s": "1"}}
    for name in sorted(set(module.UNITS.values())):
        ET.SubElement(ET.SubElement(definitions, "Unit", name=name), "BaseUnit", exponents[name])
    root.insert(list(root).index(root.find("CoSimulation")) + 1, definitions)
    for variable in root.find("ModelVariables").findall("ScalarVariable"):
        variable.find("Real").set("unit", module.UNITS[variable.get("name")])
    ET.indent(root)
    return b'<?xml version="1.0" encoding="UTF-8"?>\n' + ET.tostring(root, encoding="utf-8")


def _engine_outputs(engine_fmu: Path) -> list[str]:
    from ..description import ModelInterface

    return ModelInterface.read(engine_fmu).outputs()


def system_structure(engine_fmu: str | Path, stop_time: float, engine_values: dict | None = None,
                     speed_values: dict | None = None) -> bytes:
    """SystemStructure.ssd (SSP 1.0): the speed source's ``omega`` connected to the engine's, the
    engine's outputs as connectors, parameter values as an inline parameter set per component."""
    ET.register_namespace("ssd", SSD)
    ET.register_namespace("ssc", SSC)
    ET.register_namespace("ssv", "http://ssp-standard.org/SSP1/SystemStructureParameterValues")
    root = ET.Element(f"{{{SSD}}}SystemStructureDescription", version="1.0", name=SYSTEM_NAME)
    system = ET.SubElement(root, f"{{{SSD}}}System", name=SYSTEM_NAME)
    elements = ET.SubElement(system, f"{{{SSD}}}Elements")
    components = ((SPEED, SPEED_IDENTIFIER, [("omega", "output")], speed_values),
                  (ENGINE, "EngineMount", [("omega", "input")] + [(n, "output") for n in _engine_outputs(
                      Path(engine_fmu))], engine_values))
    for name, identifier, connectors, values in components:
        component = ET.SubElement(elements, f"{{{SSD}}}Component", name=name, source=f"resources/{identifier}.fmu",
                                  type="application/x-fmu-sharedlibrary")
        node = ET.SubElement(component, f"{{{SSD}}}Connectors")
        for connector, kind in connectors:
            ET.SubElement(ET.SubElement(node, f"{{{SSD}}}Connector", name=connector, kind=kind), f"{{{SSC}}}Real")
        if values:
            _parameter_bindings(component, values)
    connections = ET.SubElement(system, f"{{{SSD}}}Connections")
    ET.SubElement(connections, f"{{{SSD}}}Connection", startElement=SPEED, startConnector="omega",
                  endElement=ENGINE, endConnector="omega")
    ET.SubElement(root, f"{{{SSD}}}DefaultExperiment", startTime="0.0", stopTime=repr(float(stop_time)))
    ET.indent(root)
    return b'<?xml version="1.0" encoding="UTF-8"?>\n' + ET.tostring(root, encoding="utf-8")


def _parameter_bindings(component: ET.Element, values: dict) -> None:
    ssv = "http://ssp-standard.org/SSP1/SystemStructureParameterValues"
    bindings = ET.SubElement(component, f"{{{SSD}}}ParameterBindings")
    binding = ET.SubElement(bindings, f"{{{SSD}}}ParameterBinding")
    values_node = ET.SubElement(binding, f"{{{SSD}}}ParameterValues")
    parameter_set = ET.SubElement(values_node, f"{{{ssv}}}ParameterSet", version="1.0", name="values")
    parameters = ET.SubElement(parameter_set, f"{{{ssv}}}Parameters")
    for name, value in values.items():
        parameter = ET.SubElement(parameters, f"{{{ssv}}}Parameter", name=name)
        ET.SubElement(parameter, f"{{{ssv}}}Real", value=repr(float(value)))


def write_ssp(engine_fmu: str | Path, speed_fmu: str | Path, output: str | Path, stop_time: float,
              engine_values: dict | None = None, speed_values: dict | None = None) -> Path:
    """The system as an SSP archive: SystemStructure.ssd and both FMUs under resources/."""
    output = Path(output)
    with tempfile.TemporaryDirectory(prefix="ssp_") as temporary:
        archive = Path(temporary) / output.name
        with zipfile.ZipFile(archive, "w", zipfile.ZIP_DEFLATED) as ssp:
            ssp.writestr("SystemStructure.ssd", system_structure(engine_fmu, stop_time, engine_values, speed_values))
            ssp.write(engine_fmu, "resources/EngineMount.fmu")
            ssp.write(speed_fmu, f"resources/{SPEED_IDENTIFIER}.fmu")
        output.parent.mkdir(parents=True, exist_ok=True)
        atomic_write_bytes(output, archive.read_bytes())
    return output


def osp_structure(step: float = STEP, engine_values: dict | None = None, speed_values: dict | None = None) -> bytes:
    """OspSystemStructure.xml (OSP-IS 0.1) for FMUs named EngineMount.fmu and SpeedProfile.fmu beside it."""
    ET.register_namespace("", OSP)
    root = ET.Element(f"{{{OSP}}}OspSystemStructure", version="0.1")
    ET.SubElement(root, f"{{{OSP}}}StartTime").text = "0.0"
    ET.SubElement(root, f"{{{OSP}}}BaseStepSize").text = repr(float(step))
    ET.SubElement(root, f"{{{OSP}}}Algorithm").text = "fixedStep"
    simulators = ET.SubElement(root, f"{{{OSP}}}Simulators")
    for name, identifier, values in ((SPEED, SPEED_IDENTIFIER, speed_values), (ENGINE, "EngineMount", engine_values)):
        simulator = ET.SubElement(simulators, f"{{{OSP}}}Simulator", name=name, source=f"{identifier}.fmu")
        if values:
            initial = ET.SubElement(simulator, f"{{{OSP}}}InitialValues")
            for variable, value in values.items():
                node = ET.SubElement(initial, f"{{{OSP}}}InitialValue", variable=variable)
                ET.SubElement(node, f"{{{OSP}}}Real", value=repr(float(value)))
    connections = ET.SubElement(root, f"{{{OSP}}}Connections")
    connection = ET.SubElement(connections, f"{{{OSP}}}VariableConnection")
    ET.SubElement(connection, f"{{{OSP}}}Variable", simulator=SPEED, name="omega")
    ET.SubElement(connection, f"{{{OSP}}}Variable", simulator=ENGINE, name="omega")
    ET.indent(root)
    return b'<?xml version="1.0" encoding="utf-8"?>\n' + ET.tostring(root, encoding="utf-8")


def write_osp(engine_fmu: str | Path, speed_fmu: str | Path, directory: str | Path, step: float = STEP,
              engine_values: dict | None = None, speed_values: dict | None = None) -> Path:
    """OspSystemStructure.xml and copies of both FMUs in ``directory``; the structure's path."""
    directory = Path(directory)
    directory.mkdir(parents=True, exist_ok=True)
    shutil.copyfile(engine_fmu, directory / "EngineMount.fmu")
    shutil.copyfile(speed_fmu, directory / f"{SPEED_IDENTIFIER}.fmu")
    path = directory / "OspSystemStructure.xml"
    atomic_write_bytes(path, osp_structure(step, engine_values, speed_values))
    return path


def run_libcosim(structure: str | Path, stop_time: float, step: float = STEP) -> dict[str, float]:
    """Run an OspSystemStructure.xml or an .ssp in libcosim (libcosimpy) to ``stop_time``: the
    engine's peak outputs, its ``omega`` and ``crank_angle`` at the end."""
    from libcosimpy.CosimExecution import CosimExecution
    from libcosimpy.CosimObserver import CosimObserver

    structure = Path(structure)
    step_ns = round(step * 1e9)
    if structure.suffix == ".ssp":
        execution = CosimExecution.from_ssp_file(str(structure), step_ns)
    else:
        execution = CosimExecution.from_osp_config_file(str(structure))
    observer = CosimObserver.create_last_value()
    execution.add_observer(observer)
    index = execution.slave_index_from_instance_name(ENGINE)
    references = {v.name.decode(): v.reference for v in execution.slave_variables(index)}
    steps = round(stop_time / step)
    if not execution.step(steps):
        from libcosimpy._internal import get_last_error_message

        raise RuntimeError(f"libcosim stopped: {get_last_error_message()}")
    names = (*PEAKS, "omega", "crank_angle")
    values = observer.last_real_values(index, [references[n] for n in names])
    return dict(zip(names, values, strict=True))
