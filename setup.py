"""The compiled part of the package (everything else is configured in pyproject.toml)."""

from setuptools import Extension, setup

# The ESKF's inner loop in plain C on the buffer protocol: no NumPy headers or Cython needed to build it.
setup(ext_modules=[Extension("toa5g.estimators._kernels", ["estimators/_kernels.c"])])
