"""Shared helpers for the benchmark scripts: machine facts and a median-of-repeats timer."""

from __future__ import annotations

import os
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np

from toa5g._machine import machine_line  # noqa: F401  (re-exported for the scripts)

DEFAULT_EUROC = Path(os.environ.get("TOA5G_EUROC_DIR", Path(__file__).resolve().parents[2] / "shared" / "euroc"))
"""The EuRoC folder the benchmarks read by default (``TOA5G_EUROC_DIR``, else ../shared/euroc)."""


def median_time(fn: Callable[[], object], repeats: int) -> float:
    """Median wall time of ``fn()`` over ``repeats`` calls [s]."""
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        fn()
        times.append(time.perf_counter() - start)
    return float(np.median(times))
