"""Shared fixtures: one FMU built per test session, from the working tree, with its own Linux
binary (fmu_src/native/; the suite needs a C compiler: the stock-binary fallback has its own test)."""
from __future__ import annotations

import pytest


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
