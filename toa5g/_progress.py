"""Feedback for long runs: one progress bar style, and where examples write when not told.

Bars go to stderr with an ETA and are off when stderr is not a terminal (logs, pipes, CI) or when the caller
passes ``enabled=False`` (``--no-progress`` on every command and example).
"""

from __future__ import annotations

import os
import sys
from pathlib import Path
from typing import Any


def progress_bar(total: int | float | None, desc: str, unit: str = "it", enabled: bool = True, **kwargs: Any):
    """A tqdm bar (a context manager; ``update(n)``), off without a terminal or with ``enabled=False``."""
    from tqdm import tqdm

    return tqdm(total=total, desc=desc, unit=unit, disable=not enabled or not sys.stderr.isatty(),
                dynamic_ncols=True, leave=False, **kwargs)


def results_dir() -> Path:
    """Where examples write by default: ``$TOA5G_RESULTS_DIR``, else ``$XDG_DATA_HOME/toa5g/results`` (by default
    ``~/.local/share/toa5g/results``); never the source tree."""
    if os.environ.get("TOA5G_RESULTS_DIR"):
        return Path(os.environ["TOA5G_RESULTS_DIR"]).expanduser()
    data = os.environ.get("XDG_DATA_HOME") or str(Path.home() / ".local" / "share")
    return Path(data).expanduser() / "toa5g" / "results"
