"""The layers of docs/architecture.md, checked on the source: imports run one way, there is
no import cycle, no library module imports the command line, and the FMU interface does not
pull in the physics package.

The import graph is read from the source with ``ast`` (function-level imports included), so
what is checked is what the code can import, not what one test run happened to import."""
from __future__ import annotations

import ast
from pathlib import Path

import pytest

REPOSITORY = Path(__file__).resolve().parent.parent
PACKAGES = ("optimize", "fmu_src")

# Layer of each module, top (0) to bottom: a module may import its own layer and those below.
LAYERS = [
    ("command line", ("optimize.cli", "optimize.__main__")),
    ("studies and analyses", ("optimize.workflow", "optimize.study", "optimize.checkpoint", "optimize.report",
                              "optimize.compare", "optimize.sweep", "optimize.orders", "optimize.runup",
                              "optimize.designs", "optimize.reduced", "optimize.doctor", "optimize.parameters",
                              "optimize.campbell", "optimize.html_report",
                              "optimize.modes")),
    ("execution", ("optimize.execution",)),
    ("ACA and FMU interface", ("optimize.aca", "optimize.fmu")),
    ("FMU (the slave)", ("fmu_src.EngineMount",)),
    ("physics", ("fmu_src",)),
    ("files and version", ("optimize.io", "optimize")),
]


def module_name(path: Path) -> str:
    parts = list(path.relative_to(REPOSITORY).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


def project_modules() -> dict[str, Path]:
    return {module_name(p): p for package in PACKAGES for p in (REPOSITORY / package).rglob("*.py")}


def imports_of(name: str, path: Path, known: set[str]) -> set[str]:
    """Project modules ``name`` imports anywhere in its source (relative imports resolved)."""
    tree = ast.parse(path.read_text(encoding="utf-8"))
    package = name if path.name == "__init__.py" else name.rpartition(".")[0]
    found = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            targets = [alias.name for alias in node.names]
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                anchor = package.split(".")
                anchor = anchor[:len(anchor) - (node.level - 1)]
                base = ".".join(anchor + ([base] if base else []))
            # "from package import module" imports the module; "from module import name" the module
            targets = [f"{base}.{alias.name}" if f"{base}.{alias.name}" in known else base for alias in node.names]
        else:
            continue
        for target in targets:
            while target and target not in known:  # a name inside a module: the module
                target = target.rpartition(".")[0]
            if target and target != name:
                found.add(target)
    return found


def layer_of(name: str) -> int:
    best, length = None, -1
    for index, (_, prefixes) in enumerate(LAYERS):
        for prefix in prefixes:
            if (name == prefix or name.startswith(prefix + ".")) and len(prefix) > length:
                best, length = index, len(prefix)
    assert best is not None, f"{name} belongs to no layer of docs/architecture.md"
    return best


@pytest.fixture(scope="module")
def graph() -> dict[str, set[str]]:
    modules = project_modules()
    known = set(modules)
    return {name: imports_of(name, path, known) for name, path in modules.items()}


def test_the_graph_is_read_from_the_code(graph):
    # a few edges the code certainly has, so that an empty graph cannot pass the tests below
    assert "optimize.study" in graph["optimize.cli.optimise"]
    assert "optimize.execution.generation" in graph["optimize.execution.backend"]
    assert "fmu_src.simulation" in graph["fmu_src.EngineMount"]
    assert "optimize.fmu.description" in graph["optimize.fmu.driver"]


def test_there_is_no_import_cycle(graph):
    """Tarjan's strongly connected components: every one must be a single module."""
    index, low, stack, on_stack, cycles, counter = {}, {}, [], set(), [], [0]

    def visit(node):
        index[node] = low[node] = counter[0]
        counter[0] += 1
        stack.append(node)
        on_stack.add(node)
        for target in graph[node]:
            if target not in index:
                visit(target)
                low[node] = min(low[node], low[target])
            elif target in on_stack:
                low[node] = min(low[node], index[target])
        if low[node] == index[node]:
            component = []
            while True:
                member = stack.pop()
                on_stack.discard(member)
                component.append(member)
                if member == node:
                    break
            if len(component) > 1:
                cycles.append(sorted(component))

    for node in sorted(graph):
        if node not in index:
            visit(node)
    assert cycles == []


def test_imports_run_one_way(graph):
    upward = [(source, target) for source, targets in graph.items() for target in targets
              if layer_of(target) < layer_of(source)]
    assert upward == [], "imports of a layer above: " + ", ".join(f"{s} -> {t}" for s, t in upward)


def test_no_library_module_imports_the_command_line(graph):
    offenders = [s for s, targets in graph.items() if layer_of(s) != 0
                 and any(t.startswith("optimize.cli") for t in targets)]
    assert offenders == []


# what a command module may define besides register(parser, command) and functions of the parsed
# arguments: the display of progress
CLI_CLASSES = {"optimize.cli.optimise": {"Progress"}, "optimize.cli.common": {"UsageError"}}
NUMERICAL = ("numpy", "scipy", "fmu_src")


def test_the_command_line_only_parses_calls_and_prints(graph):
    """docs/architecture.md: optimize.cli parses, checks, calls one library function and prints.
    No command module imports the physics or a numerical library (where a computation would
    start), and each defines only its register(parser, command), functions of the parsed
    arguments and its progress display; common.py holds the option types and checks."""
    modules = {name: path for name, path in project_modules().items() if name.startswith("optimize.cli")}
    assert len(modules) >= 9
    offenders = []
    for name, path in sorted(modules.items()):
        assert not {t for t in graph[name] if t.startswith("fmu_src")}, f"{name} imports the physics"
        tree = ast.parse(path.read_text(encoding="utf-8"))
        for node in ast.walk(tree):
            if isinstance(node, (ast.Import, ast.ImportFrom)):
                imported = [alias.name for alias in node.names] if isinstance(node, ast.Import) else [node.module or ""]
                offenders += [f"{name} imports {m}" for m in imported if m.split(".")[0] in NUMERICAL]
        for node in tree.body:
            if isinstance(node, ast.ClassDef) and node.name not in CLI_CLASSES.get(name, set()):
                offenders.append(f"{name} defines class {node.name}")
            if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)) and name not in (
                    "optimize.cli", "optimize.cli.common"):
                first = node.args.args[0].arg if node.args.args else None
                if first not in ("args", "parser"):
                    offenders.append(f"{name}.{node.name}({first or ''}...) is not a function of the parsed arguments")
    assert offenders == [], "; ".join(offenders)


def reachable(graph, start: str) -> set[str]:
    seen, todo = set(), [start]
    while todo:
        node = todo.pop()
        for target in graph[node]:
            if target not in seen:
                seen.add(target)
                todo.append(target)
    return seen


@pytest.mark.parametrize("module", ["optimize.fmu.description", "optimize.fmu.driver", "optimize.execution.local",
                                    "optimize.execution.dask", "optimize.study", "optimize.checkpoint",
                                    "optimize.aca"])
def test_the_evaluation_path_does_not_import_the_physics(graph, module):
    """The FMU interface and everything the optimiser evaluates through knows the FMU by its
    model description only (the physics runs inside the FMU)."""
    assert not {m for m in reachable(graph, module) if m.startswith("fmu_src")}


def test_the_physics_knows_nothing_of_the_optimiser_or_of_fmi(graph):
    for name, targets in graph.items():
        if name.startswith("fmu_src") and name != "fmu_src.EngineMount":
            assert not {t for t in targets if not t.startswith("fmu_src")}, name


def test_the_backends_implement_the_declared_protocol(fmu_path):
    from optimize.execution.backend import Backend, SerialBackend
    from optimize.execution.dask import DaskEvaluator
    from optimize.execution.local import EvaluationSettings, LocalEvaluator
    from optimize.fmu.description import cycle_duration

    assert isinstance(SerialBackend(lambda designs: None), Backend)
    with LocalEvaluator(EvaluationSettings(str(fmu_path), cycle_duration(159.0))) as local:
        assert isinstance(local, Backend)
    # a Dask evaluator needs a cluster (tests/test_parallel.py runs one): its class has every member
    members = {"workers", "overlaps", "stream_groups", "evaluate", "describe", "advance", "submit", "submit_group",
               "next_completed", "close"}
    assert members <= {n for n in dir(Backend) if not n.startswith("_")} | set(Backend.__annotations__)
    assert all(hasattr(DaskEvaluator, m) for m in members)
