"""Candidate mounting points for ``toa5g place``: the built-in ceiling grid, CSV files, deployment files."""

from __future__ import annotations

import math
import os
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from toa5g.radio import (
    DEPLOYMENT_SUFFIXES,
    Deployment,
    Room,
)

CEILING_GRID = "ceiling-grid"
"""The ``candidates`` name of the built-in candidate set (``ceiling_grid``); ``ceiling-grid:S`` sets the spacing."""


# -- candidates ----------------------------------------------------------------------------------
def ceiling_grid(room: Room, spacing_m: float = 2.0, below_m: float = 0.2, inset_m: float = 0.2,
                 walls: bool = True) -> np.ndarray:
    """The built-in candidate mounting points of a room, (M, 3) [m].

    A regular grid ``below_m`` under the ceiling (z = room.max[2] − below_m) over the room's floor plan shrunk by
    ``inset_m`` on every side, with the number of points per axis chosen so that their spacing is closest to
    ``spacing_m`` (at least 2 per axis: the corners are always there), plus (``walls``) a ring of wall points at
    mid-height, ``inset_m`` in front of the walls, spaced the same way along each wall. For the paper's
    8 m × 8 m × 3.5 m room: 5 × 5 ceiling points at z = 3.3 m (1.9 m apart) and 16 wall points at z = 1.75 m,
    41 in all.
    """
    if not (spacing_m > 0 and math.isfinite(spacing_m)):
        raise ValueError(f"ceiling grid: spacing must be a finite number > 0 m, got {spacing_m!r}")
    lo, hi = np.array(room.min, float), np.array(room.max, float)
    lo_xy, hi_xy = lo[:2] + inset_m, hi[:2] - inset_m
    if np.any(hi_xy <= lo_xy) or not hi[2] - below_m > lo[2]:
        raise ValueError(f"ceiling grid: the room {list(room.min)}..{list(room.max)} m is too small for a grid "
                         f"{below_m} m below its ceiling and {inset_m} m inside its walls")

    def axis(a: float, b: float) -> np.ndarray:
        return np.linspace(a, b, max(2, round((b - a) / spacing_m) + 1))

    xs, ys = axis(lo_xy[0], hi_xy[0]), axis(lo_xy[1], hi_xy[1])
    z_ceiling = hi[2] - below_m
    gx, gy = np.meshgrid(xs, ys, indexing="ij")
    points = [np.column_stack([gx.ravel(), gy.ravel(), np.full(gx.size, z_ceiling)])]
    if walls:
        z_wall = 0.5 * (lo[2] + hi[2])
        ring = [(x, lo_xy[1]) for x in xs] + [(x, hi_xy[1]) for x in xs]
        ring += [(lo_xy[0], y) for y in ys[1:-1]] + [(hi_xy[0], y) for y in ys[1:-1]]
        points.append(np.column_stack([np.array(ring, float), np.full(len(ring), z_wall)]))
    return np.round(np.concatenate(points), 9)  # no 1.9600000000000009 in the files written from it


def candidate_positions(candidates: str | os.PathLike | np.ndarray | Sequence[Sequence[float]],
                        deployment: Deployment) -> tuple[np.ndarray, str]:
    """(M, 3) candidate positions [m] and a label saying where they came from.

    ``candidates``: an (M, 3) array; ``"ceiling-grid"`` or ``"ceiling-grid:SPACING"`` (``ceiling_grid`` of the
    deployment's room, spacing in m); a CSV file of ``x,y,z`` rows [m] (commas or blanks between the numbers; ``#``
    comments, blank lines and one header line are skipped); or a deployment file (.toml/.yaml/.yml/.json) whose base
    stations are the candidates.

    Raises:
        ValueError: no candidates, a row without exactly 3 numbers, or a non-finite coordinate (the message names
            the file and line). FileNotFoundError: no such candidate file.
    """
    if isinstance(candidates, str) and candidates.split(":")[0] == CEILING_GRID:
        _, sep, spacing = candidates.partition(":")
        try:
            spacing_m = float(spacing) if sep else 2.0
        except ValueError:
            raise ValueError(f"candidates {candidates!r}: expected ceiling-grid or ceiling-grid:SPACING with "
                             "SPACING in m") from None
        label = f"{CEILING_GRID} ({spacing_m:g} m)"
        return ceiling_grid(deployment.room, spacing_m), label
    if isinstance(candidates, str | os.PathLike):
        path = Path(candidates).expanduser()
        if not path.is_file():
            raise FileNotFoundError(f"candidates {str(candidates)!r}: no such file; pass a CSV of x,y,z rows, a "
                                    f"deployment file or {CEILING_GRID}")
        if path.suffix.lower() in DEPLOYMENT_SUFFIXES:
            return Deployment.load(path).p_WA, str(path)
        return _read_csv(path), str(path)
    points = np.asarray(candidates, float)
    if points.ndim != 2 or points.shape[1] != 3:
        raise ValueError(f"candidates: expected an (M, 3) array of positions [m], got shape {points.shape}")
    if len(points) == 0:
        raise ValueError("candidates: no candidate positions (an empty array)")
    bad = ~np.all(np.isfinite(points), axis=1)
    if np.any(bad):
        raise ValueError(f"candidates: row {int(np.argmax(bad))} is not finite ({points[bad][0].tolist()}); "
                         "every candidate needs 3 finite coordinates [m]")
    return points, f"{len(points)} given points"


def _read_csv(path: Path) -> np.ndarray:
    try:
        lines = path.read_text(encoding="utf-8").splitlines()
    except (OSError, UnicodeDecodeError) as exc:
        raise ValueError(f"candidate file {path}: cannot read it ({exc})") from None
    rows: list[list[float]] = []
    header_seen = False
    for number, line in enumerate(lines, start=1):
        text = line.split("#", 1)[0].strip()
        if not text:
            continue
        fields = [f for f in text.replace(",", " ").split()]
        try:
            values = [float(f) for f in fields]
        except ValueError:
            if rows or header_seen:
                raise ValueError(f"candidate file {path}: line {number}: expected 3 numbers x, y, z [m], got "
                                 f"{line.strip()!r}") from None
            header_seen = True  # one header line (e.g. "x,y,z") before the numbers
            continue
        if len(values) != 3:
            raise ValueError(f"candidate file {path}: line {number}: expected 3 numbers x, y, z [m], got "
                             f"{len(values)} ({line.strip()!r})")
        if not all(math.isfinite(v) for v in values):
            raise ValueError(f"candidate file {path}: line {number}: non-finite coordinate in {line.strip()!r}; "
                             "every candidate needs 3 finite numbers [m]")
        rows.append(values)
    if not rows:
        raise ValueError(f"candidate file {path}: no candidate positions (expected x,y,z rows [m])")
    return np.array(rows, float)
