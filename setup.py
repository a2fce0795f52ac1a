"""The one compiled part of the package: fmu_src._peak (fmu_src/native/peak.c), the peak of a
design over a stored cycle. It is optional: without a C compiler the install goes on and
fmu_src.peak computes the same doubles with numpy (docs/performance.md, "The pruned peak").
Everything else is in pyproject.toml."""
import sys

from setuptools import Extension, setup

# No fused multiply-add and no errno handling for sqrt: the kernel's arithmetic is the numpy
# fallback's, operation for operation (fmu_src/peak.py).
FLAGS = [] if sys.platform == "win32" else ["-O3", "-ffp-contract=off", "-fno-math-errno"]

setup(
    ext_modules=[
        Extension("fmu_src._peak", ["fmu_src/native/peak.c"], py_limited_api=True, optional=True,
                  define_macros=[("Py_LIMITED_API", "0x030B0000")], extra_compile_args=FLAGS),
    ],
    options={"bdist_wheel": {"py_limited_api": "cp311"}},
)
