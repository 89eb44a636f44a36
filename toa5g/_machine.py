"""Facts about the machine that timings and sweep reports print beside their numbers."""

from __future__ import annotations

import os
import platform

import numpy as np


def machine_line() -> str:
    """Python, numpy and its BLAS, CPU count, architecture."""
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
