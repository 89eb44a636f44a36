"""toa5g: 5G Time-of-Arrival + IMU localization of MAVs indoors, with a MuJoCo quadrotor in the loop.

Subpackages: ``toa5g.radio`` (ranges), ``toa5g.estimators`` (filters, metrics), ``toa5g.env``
(trajectories, datasets, MuJoCo, IMU synthesis, replay, closed-loop flight, Gymnasium envs),
``toa5g.assets`` (MJCF models).

``import toa5g`` registers the Gymnasium environments (``ToA5GHover-v0``, ``ToA5GTrack-v0``) without importing gymnasium
itself, so ``import toa5g.radio`` / ``toa5g.estimators`` stay light: if gymnasium is already loaded they
are registered at once, otherwise right after gymnasium's own import finishes.
"""

import importlib.abc
import importlib.util
import sys
from importlib.metadata import PackageNotFoundError, version

try:
    __version__ = version("toa5g")
except PackageNotFoundError:  # running from a source tree that is not installed
    __version__ = "0+unknown"

ENV_IDS = {"ToA5GHover-v0": "toa5g.env._gym:ToA5GHoverEnv", "ToA5GTrack-v0": "toa5g.env._gym:ToA5GTrackEnv"}


def register_envs() -> None:
    """Register the toa5g environments with Gymnasium (idempotent)."""
    from gymnasium.envs.registration import register, registry

    for env_id, entry_point in ENV_IDS.items():
        if env_id not in registry:
            register(id=env_id, entry_point=entry_point, disable_env_checker=False)


class _RegisterAfterGymnasium(importlib.abc.MetaPathFinder):
    """Runs ``register_envs`` once, right after ``gymnasium`` has been imported."""

    def find_spec(self, name, path, target=None):
        if name != "gymnasium":
            return None
        sys.meta_path.remove(self)
        spec = importlib.util.find_spec(name)
        if spec is None or spec.loader is None:
            return spec
        exec_module = spec.loader.exec_module

        def exec_and_register(module):
            exec_module(module)
            register_envs()

        spec.loader.exec_module = exec_and_register
        return spec


if "gymnasium" in sys.modules:
    register_envs()
elif not any(isinstance(f, _RegisterAfterGymnasium) for f in sys.meta_path):
    sys.meta_path.insert(0, _RegisterAfterGymnasium())

__all__ = ["ENV_IDS", "__version__", "register_envs"]
