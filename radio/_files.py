"""Files read and written safely.

Outputs are checked before a run starts, written under a temporary name and renamed when complete: a failed or
interrupted write never leaves a partial or 0-byte file where the result should be (the rename is atomic on POSIX
and Windows), and a path that cannot be written is reported before hours of work, not after. Inputs: one parser for
the TOML/YAML/JSON files (deployments, sweep configs, sensor.yaml) whose syntax errors name the file and where, and
the errors a damaged ``.npz`` raises.
"""

from __future__ import annotations

import contextlib
import errno
import os
import zipfile
import zlib
from collections.abc import Iterator
from pathlib import Path
from typing import Any

CONFIG_FORMATS = {".toml": "TOML", ".yaml": "YAML", ".yml": "YAML", ".json": "JSON"}
"""The suffixes ``parse_config_text`` reads, and their formats."""

NPZ_READ_ERRORS = (OSError, ValueError, KeyError, EOFError, zipfile.BadZipFile, zlib.error)
"""What ``np.load`` of a damaged ``.npz`` raises: empty, truncated, not a zip, a member missing from the archive."""


def parse_config_text(path: str | os.PathLike, text: str, kind: str | None = None) -> Any:
    """The data of a TOML, YAML or JSON file (``kind``, default by its suffix); ValueError ``PATH: not valid YAML:
    line 2, column 4: ...`` on a syntax error, or for another suffix."""
    path = Path(path)
    kind = kind or CONFIG_FORMATS.get(path.suffix.lower())
    if kind is None:
        raise ValueError(f"{path}: expected a .toml, .yaml/.yml or .json file, got {path.suffix or 'no suffix'!r}")
    import yaml

    try:
        if kind == "TOML":
            import tomllib

            return tomllib.loads(text)
        if kind == "YAML":
            return yaml.safe_load(text)
        import json

        return json.loads(text)
    except (ValueError, yaml.YAMLError) as exc:  # TOMLDecodeError and JSONDecodeError are ValueErrors
        mark = getattr(exc, "problem_mark", None)
        detail = (f"line {mark.line + 1}, column {mark.column + 1}: {exc.problem}" if mark is not None
                  else " ".join(str(exc).split()))
        raise ValueError(f"{path}: not valid {kind}: {detail}") from None


class OutputPathError(ValueError):
    """An output path that cannot be written (missing folder, a directory, no permission, a wrong suffix)."""


def check_output_path(path: str | os.PathLike, what: str, suffix: str | None = None) -> Path:
    """``path`` if a file can be written there, else ``OutputPathError`` saying why and how to fix it.

    Args:
        what: the flag or argument it came from, for the message (``--json``).
        suffix: the file name's required ending (``.rrd``), if any.
    """
    path = Path(path).expanduser()
    if suffix is not None and path.suffix != suffix:
        raise OutputPathError(f"{what} {path}: expected a file name ending in {suffix}")
    if path.is_dir():
        raise OutputPathError(f"{what} {path}: is a directory; give a file name inside it")
    folder = path.parent
    if not folder.is_dir():
        raise OutputPathError(f"{what} {path}: the folder {folder} does not exist; create it first")
    if not os.access(folder, os.W_OK | os.X_OK) or (path.exists() and not os.access(path, os.W_OK)):
        raise OutputPathError(f"{what} {path}: not writable (permissions); choose another path")
    return path


@contextlib.contextmanager
def atomic_output(path: str | os.PathLike) -> Iterator[Path]:
    """Yield a temporary path beside ``path``; on success it is renamed to ``path``, on any error removed.

    A full disk becomes an ``OutputPathError`` that names the file.
    """
    path = Path(path)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    try:
        yield tmp
        os.replace(tmp, path)
    except OSError as exc:
        tmp.unlink(missing_ok=True)
        if exc.errno == errno.ENOSPC:
            raise OutputPathError(f"{path}: the disk is full; nothing was written") from None
        raise
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise


def write_text_atomic(path: str | os.PathLike, text: str) -> Path:
    """Write ``text`` (UTF-8) to ``path`` through ``atomic_output``."""
    with atomic_output(path) as tmp:
        tmp.write_text(text, encoding="utf-8")
    return Path(path)
