"""The sweep's results store: one JSON line per finished run, appended and flushed as each run ends.

Why JSON lines (and not SQLite or Parquet): a sweep has one writer (the driver process) and a few
hundred to a few thousand records of a few kB each. An append-only text file needs no dependency, and a
crash can leave at most one partial last line, which is detected here and cut off (that run simply
runs again). It reads in any language, greps, and merges across machines with ``cat``. SQLite would
also survive a crash, but its file locks are unreliable on the network file systems of clusters; Parquet
cannot append a row without rewriting the file.

Per-run arrays for the plots (decimated trajectories, error samples) go beside it as
``runs/<run_id>.npz``, written before the record: a record in the file means its arrays are there.
"""

from __future__ import annotations

import fcntl
import json
import os
import re
from pathlib import Path
from typing import Any

import numpy as np

RECORDS = "records.jsonl"
ARRAYS = "runs"


_RUN_ID = re.compile(r"[A-Za-z0-9_-]{1,128}")


class ResultsStoreError(RuntimeError):
    """The results folder cannot be used as it is (corrupt record, another sweep writing to it)."""


def read_records(path: str | os.PathLike) -> list[dict[str, Any]]:
    """Every complete record of a store file, oldest first (a partial last line is skipped).

    Raises:
        ResultsStoreError: a line other than the last is not a JSON object (the file was edited or
            two writers mixed their lines).
    """
    path = Path(path)
    if not path.is_file():
        return []
    text = path.read_text()
    lines = text.split("\n")
    complete = lines[:-1]  # the text after the last newline is a partial record (or empty)
    records = []
    for number, line in enumerate(complete, 1):
        if not line.strip():
            continue
        try:
            record = json.loads(line)
        except json.JSONDecodeError as exc:
            raise ResultsStoreError(f"{path}, line {number}: not a JSON record ({exc.msg}); delete that line "
                                    "(its run then runs again) or point --out at a fresh folder") from None
        if not isinstance(record, dict) or "run_id" not in record:
            raise ResultsStoreError(f"{path}, line {number}: expected a JSON object with a 'run_id', got "
                                    f"{line[:80]!r}; is this a toa5g sweep folder?")
        records.append(record)
    return records


def latest_records(records: list[dict[str, Any]]) -> dict[str, dict[str, Any]]:
    """The newest record of each run id (a run retried after a failure keeps only its last outcome)."""
    return {r["run_id"]: r for r in records}


class ResultsStore:
    """The records and arrays of one sweep folder, held by one writer at a time.

    Use as a context manager: it takes an exclusive lock on the folder (a second sweep into the same
    folder fails at once instead of interleaving its lines) and cuts a partial last line left by a crash.
    """

    def __init__(self, folder: str | os.PathLike):
        self.folder = Path(folder)
        self.path = self.folder / RECORDS
        self._lock = None
        self._sink = None

    def __enter__(self) -> ResultsStore:
        self.folder.mkdir(parents=True, exist_ok=True)
        (self.folder / ARRAYS).mkdir(exist_ok=True)
        self._lock = open(self.folder / ".lock", "w")
        try:
            fcntl.flock(self._lock, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            self._lock.close()
            raise ResultsStoreError(f"{self.folder}: another sweep is writing to this folder; wait for it or "
                                    "use another --out") from None
        self._cut_partial_tail()
        self._sink = open(self.path, "a")
        return self

    def __exit__(self, *exc: object) -> None:
        self._sink.close()
        self._lock.close()

    def _cut_partial_tail(self) -> None:
        if not self.path.is_file():
            return
        data = self.path.read_bytes()
        end = data.rfind(b"\n") + 1
        if end < len(data):
            with open(self.path, "r+b") as f:
                f.truncate(end)

    def records(self) -> list[dict[str, Any]]:
        return read_records(self.path)

    def append(self, record: dict[str, Any], arrays: dict[str, np.ndarray] | None = None) -> None:
        """Write a run's arrays, then its record, and force both to disk."""
        if arrays:
            target = self.folder / ARRAYS / f"{record['run_id']}.npz"
            partial = target.with_suffix(".partial.npz")
            np.savez_compressed(partial, **arrays)
            os.replace(partial, target)
        self._sink.write(json.dumps(record, allow_nan=False) + "\n")
        self._sink.flush()
        os.fsync(self._sink.fileno())


def load_arrays(folder: str | os.PathLike, run_id: str) -> dict[str, np.ndarray] | None:
    """The arrays a run stored beside its record (None if it stored none)."""
    from toa5g.radio._files import NPZ_READ_ERRORS

    if not isinstance(run_id, str) or not _RUN_ID.fullmatch(run_id):
        raise ResultsStoreError(f"{Path(folder) / RECORDS}: run id {run_id!r} is not a toa5g run id (letters, digits, "
                                "- and _); the file was edited?")
    path = Path(folder) / ARRAYS / f"{run_id}.npz"
    if not path.is_file():
        return None
    try:
        with np.load(path, allow_pickle=False) as data:
            return {k: data[k] for k in data.files}
    except NPZ_READ_ERRORS as exc:
        raise ResultsStoreError(f"{path}: a damaged run file ({exc or type(exc).__name__}); delete it and its record "
                                "line in records.jsonl, then rerun the sweep to redo that run") from None
