"""Output files written safely: checked before a run starts, written under a temporary name, renamed when complete.

A failed or interrupted write never leaves a partial or 0-byte file where the result should be (the rename is
atomic on POSIX and Windows), and a path that cannot be written is reported before hours of work, not after.
"""

from __future__ import annotations

import contextlib
import errno
import os
from collections.abc import Iterator
from pathlib import Path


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
