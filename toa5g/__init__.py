"""toa5g: 5G Time-of-Arrival + IMU localization of MAVs indoors, with a MuJoCo quadrotor in the loop.

Subpackages: ``toa5g.radio`` (ranges), ``toa5g.estimators`` (filters, metrics), ``toa5g.env``
(trajectories, datasets, MuJoCo, IMU synthesis, replay), ``toa5g.assets`` (MJCF models).
"""

from importlib.metadata import PackageNotFoundError, version

try:
    __version__ = version("toa5g")
except PackageNotFoundError:  # running from a source tree that is not installed
    __version__ = "0+unknown"

__all__ = ["__version__"]
