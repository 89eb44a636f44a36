"""The compiled part of the package (everything else is configured in pyproject.toml)."""

from setuptools import Extension, setup

# The ESKF's inner loop and the envs' control law, in plain C on the buffer protocol: no NumPy headers or
# Cython are needed to build them. Each has a NumPy reference in the package that a test holds it equal to.
setup(ext_modules=[Extension("toa5g.estimators._kernels", ["estimators/_kernels.c"]),
                   Extension("toa5g.env._kernels", ["env/_kernels.c"])])
