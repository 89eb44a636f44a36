"""Shared fixtures: where the EuRoC and QuaDRiGa test data live.

``TOA5G_EUROC_DIR`` / ``TOA5G_QUADRIGA_DIR`` point at them (default ``../shared/...`` next to the
repository). Without the data the tests that need it skip, unless ``TOA5G_REQUIRE_DATA=1`` (set by
``.ci/run``), where a missing folder is a failure.
"""

from __future__ import annotations

import os
from collections.abc import Callable
from pathlib import Path

import pytest

import toa5g  # noqa: F401  (before any test module imports mujoco: it picks a headless OpenGL backend, as for a user)

REPO = Path(__file__).resolve().parents[1]
EUROC = Path(os.environ.get("TOA5G_EUROC_DIR", REPO.parent / "shared" / "euroc"))
QUADRIGA = Path(os.environ.get("TOA5G_QUADRIGA_DIR", REPO.parent / "shared" / "quadriga"))
REFERENCE = Path(os.environ.get("TOA5G_REFERENCE_DIR", REPO.parent / "shared" / "reference"))
REQUIRE_DATA = os.environ.get("TOA5G_REQUIRE_DATA") == "1"


def _data(path: Path) -> Path:
    if not path.is_dir():
        message = f"test data folder {path} is missing (set TOA5G_EUROC_DIR / TOA5G_QUADRIGA_DIR)"
        if REQUIRE_DATA:
            pytest.fail(message)
        pytest.skip(message)
    return path


@pytest.fixture(scope="session")
def euroc_dir() -> Path:
    return _data(EUROC)


@pytest.fixture(scope="session")
def sequences(euroc_dir: Path) -> dict[str, tuple[Path, Path | None]]:
    """name → (sequence folder, ground-truth override or None)."""
    return {
        "V1_01_easy": (euroc_dir / "V1_01_easy", euroc_dir / "V1_01_easy/groundtruth_tum/V1_01_easy_original.txt"),
        "V1_03_difficult": (euroc_dir / "V1_03_difficult", None),
        "V2_02_medium": (euroc_dir / "V2_02_medium", None),
    }


@pytest.fixture(scope="session")
def reference_dir() -> Path:
    """The folder of the paper's tables (``TOA5G_REFERENCE_DIR``; it may be missing outside CI)."""
    return REFERENCE


@pytest.fixture(scope="session")
def quadriga_file() -> Callable[[str, str], Path]:
    """(sequence, scenario short name) -> the stored-channel file ``<SEQUENCE>/<channel model>.npz``."""
    from toa5g.radio import get_scenario

    folder = _data(QUADRIGA)
    return lambda sequence, scenario: folder / sequence / f"{get_scenario(scenario).channel_model}.npz"
