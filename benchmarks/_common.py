"""Shared helpers for the benchmark scripts: machine facts and a median-of-repeats timer."""

from __future__ import annotations

import os
import platform
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np

DEFAULT_EUROC = Path(os.environ.get("TOA5G_EUROC_DIR", Path(__file__).resolve().parents[2] / "shared" / "euroc"))
"""The EuRoC folder the benchmarks read by default (``TOA5G_EUROC_DIR``, else ../shared/euroc)."""


def machine_line() -> str:
    """Python, numpy and its BLAS, CPU count: printed at the top of every table."""
    blas = "unknown BLAS"
    try:
        from threadpoolctl import threadpool_info

        info = [f"{i['internal_api']} {i.get('version', '')}" for i in threadpool_info() if i["user_api"] == "blas"]
        blas = ", ".join(info) or blas
    except ImportError:
        cfg = np.show_config(mode="dicts") if hasattr(np, "show_config") else {}
        blas = str(cfg.get("Build Dependencies", {}).get("blas", {}).get("name", blas))
    return (f"python {platform.python_version()}, numpy {np.__version__} ({blas}), "
            f"{os.cpu_count()} CPUs, {platform.machine()}")


def median_time(fn: Callable[[], object], repeats: int) -> float:
    """Median wall time of ``fn()`` over ``repeats`` calls [s]."""
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        fn()
        times.append(time.perf_counter() - start)
    return float(np.median(times))
