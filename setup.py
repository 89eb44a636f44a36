"""The compiled part of the package (everything else is configured in pyproject.toml)."""

import sys

from setuptools import Extension, setup

# The ESKF's inner loop and the envs' step code, in plain C on the buffer protocol: no NumPy headers or Cython
# are needed to build it. Each function has a NumPy reference in the package that a test holds it equal to. No
# fused multiply-add contraction, so that a platform with FMA (aarch64) computes the same bits as one without.
flags = [] if sys.platform == "win32" else ["-ffp-contract=off"]
setup(ext_modules=[Extension("toa5g.estimators._kernels", ["estimators/_kernels.c"], extra_compile_args=flags)])
