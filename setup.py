"""The two compiled parts of the package, both optional: without a C compiler the install goes on
and Python does the same work with the same results.

- fmu_src._peak (fmu_src/native/peak.c): the peak of a design over a stored cycle; without it
  fmu_src.peak computes the same doubles with numpy (docs/performance.md, "The pruned peak").
- optimize.fmu._design_calls (optimize/fmu/c_host/design_calls.c): one design's seven FMI calls
  made from C by the driver; without it the driver makes them through ctypes (docs/performance.md,
  "Round eight").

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
        Extension("optimize.fmu._design_calls", ["optimize/fmu/c_host/design_calls.c"], py_limited_api=True,
                  optional=True, define_macros=[("Py_LIMITED_API", "0x030B0000")],
                  extra_compile_args=[] if sys.platform == "win32" else ["-O2"]),
    ],
    options={"bdist_wheel": {"py_limited_api": "cp311"}},
)
