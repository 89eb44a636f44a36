"""MJCF models shipped with toa5g, read through importlib.resources."""

from __future__ import annotations

from importlib import resources
from pathlib import Path

__all__ = ["QUADROTOR_XML", "SCENE_XML", "asset_path"]


def asset_path(*parts: str) -> Path:
    """Filesystem path of a packaged asset, e.g. ``asset_path("quadrotor", "scene.xml")``."""
    path = Path(str(resources.files(__name__).joinpath(*parts)))
    if not path.exists():
        raise FileNotFoundError(f"no packaged asset {'/'.join(parts)!r} under {path.parent}")
    return path


SCENE_XML = asset_path("quadrotor", "scene.xml")
QUADROTOR_XML = asset_path("quadrotor", "quadrotor.xml")
