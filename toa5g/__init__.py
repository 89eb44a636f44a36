"""toa5g: 5G Time-of-Arrival + IMU localization of MAVs indoors, with a MuJoCo quadrotor in the loop.

Subpackages: ``toa5g.radio`` (ranges), ``toa5g.estimators`` (filters, metrics), ``toa5g.env``
(trajectories, datasets, MuJoCo, IMU synthesis, replay, closed-loop flight, Gymnasium envs),
``toa5g.assets`` (MJCF models).

``import toa5g`` registers the Gymnasium environments (``ToA5GHover-v0``, ``ToA5GTrack-v0``) without importing gymnasium
itself, so ``import toa5g.radio`` / ``toa5g.estimators`` stay light: if gymnasium is already loaded they
are registered at once, otherwise right after gymnasium's own import finishes.
"""

import ctypes.util
import importlib.abc
import importlib.util
import os
import sys
from importlib.metadata import PackageNotFoundError, version

from toa5g._progress import progress_bar, results_dir

try:
    __version__ = version("toa5g")
except PackageNotFoundError:  # running from a source tree that is not installed
    __version__ = "0+unknown"

def headless_gl() -> str | None:
    """The OpenGL backend MuJoCo should render with on this machine when the user chose none: None where a display
    is there (MuJoCo's own default, GLFW, works) or off Linux; otherwise ``egl`` when libEGL is installed (GPU, or
    Mesa's software EGL), else ``osmesa`` when libOSMesa is, else None (rendering then fails with a message that
    names ``MUJOCO_GL``)."""
    if not sys.platform.startswith("linux") or os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY"):
        return None
    for backend, library in (("egl", "EGL"), ("osmesa", "OSMesa")):
        if ctypes.util.find_library(library):
            return backend
    return None


# MuJoCo picks its GL backend when it is first imported: choose one for a headless machine before that happens
# (``import toa5g`` runs before any toa5g module imports mujoco). A user's own MUJOCO_GL always stands.
if "MUJOCO_GL" not in os.environ and "mujoco" not in sys.modules and (_gl := headless_gl()) is not None:
    os.environ["MUJOCO_GL"] = _gl

ENV_IDS = {"ToA5GHover-v0": ("toa5g.env._gym:make_hover", "toa5g.env._vector:make_hover_vector"),
           "ToA5GTrack-v0": ("toa5g.env._gym:make_track", "toa5g.env._vector:make_track_vector")}
"""Each id's entry point (the env in a ``TimeLimit`` at its own episode length, ``toa5g.env._gym.make_env``) and
vector entry point (the batched vector env, ``toa5g.env._vector``)."""


def register_envs() -> None:
    """Register the toa5g environments with Gymnasium (idempotent)."""
    from gymnasium.envs.registration import register, registry

    for env_id, (entry_point, vector_entry_point) in ENV_IDS.items():
        if env_id not in registry:
            register(id=env_id, entry_point=entry_point, vector_entry_point=vector_entry_point,
                     disable_env_checker=False)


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

__all__ = ["ENV_IDS", "__version__", "headless_gl", "progress_bar", "register_envs", "results_dir"]
