"""Shared fixtures: one FMU built per test session, from the working tree, with its own Linux
binary (fmu_src/native/; the full suite needs a C compiler: the stock-binary fallback has its own test).

`pytest -m "not slow"` is the unit subset: no C compiler, no FMU build, no subprocess. Rather than
decorate hundreds of tests, the marker is given here, at collection, to every test that needs one of
the fixtures below, directly or through another fixture (``item.fixturenames`` is the transitive
closure), so a new test that takes ``fmu_path`` is slow without anyone remembering to say so.
A module adds its own expensive fixtures to the rule by naming them in ``SLOW_FIXTURES``. Modules
whose tests spawn `engine-mount`, fmpy or a compiler without these fixtures mark themselves
(``pytestmark``), and a test that takes more than ~2 s on its own carries ``@pytest.mark.slow``."""
from __future__ import annotations

import pytest

# The session fixtures whose set-up compiles C: the FMU's own binary, the C host.
NEEDS_THE_BUILD = frozenset({"fmu_path", "design_space", "host", "extracted"})


def pytest_collection_modifyitems(config, items):
    for item in items:
        slow_fixtures = NEEDS_THE_BUILD.union(getattr(getattr(item, "module", None), "SLOW_FIXTURES", ()))
        if slow_fixtures.intersection(getattr(item, "fixturenames", ())):
            item.add_marker(pytest.mark.slow)


@pytest.fixture(scope="session")
def fmu_path(tmp_path_factory):
    from optimize.fmu.build import build

    return build(tmp_path_factory.mktemp("fmu") / "EngineMount.fmu", binary="native")


@pytest.fixture(scope="session")
def design_space(fmu_path):
    """The design variables as the FMU's model description declares them."""
    from optimize.fmu.description import ModelInterface

    return ModelInterface.read(fmu_path).design


@pytest.fixture(scope="session")
def host(tmp_path_factory):
    """optimize/fmu/c_host/host.c, compiled: a host process without Python."""
    import sys

    from optimize.fmu import native_host

    if not sys.platform.startswith("linux"):
        pytest.skip("the C host is built on Linux only")
    if native_host.find_compiler() is None:
        pytest.skip("no C compiler")
    return native_host.compile(native_host.HOST_SOURCE, tmp_path_factory.mktemp("c_host") / "host")


@pytest.fixture(scope="session")
def extracted(fmu_path, tmp_path_factory):
    from optimize.fmu import native_host

    return native_host.extract(fmu_path, tmp_path_factory.mktemp("c_host_fmu"))
