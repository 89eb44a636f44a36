"""Loaders for EuRoC ASL folders and TUM trajectory files.

Every problem in a file raises :class:`DatasetError` naming the file, the line and what was wrong.
Nanosecond stamps are converted on entry to float seconds relative to the first ground-truth stamp
(``t0_ns``), so all streams share one clock.
"""

from __future__ import annotations

import gzip
import math
import zlib
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from toa5g.radio import atomic_output
from toa5g.radio._files import parse_config_text

from ._imu import ADIS16448, BIAS0_KEYS, ImuData, ImuProfile
from ._trajectory import Trajectory


class DatasetError(ValueError):
    """A dataset file is missing or malformed."""


def _open_text(path: Path):
    return gzip.open(path, "rt", encoding="utf-8") if path.suffix == ".gz" else open(path, encoding="utf-8")


def _find(folder: Path, *relative: str) -> Path | None:
    """The first of ``relative`` (or its ``.gz``) that exists under ``folder``."""
    for rel in relative:
        for candidate in (folder / rel, folder / (rel + ".gz")):
            if candidate.is_file():
                return candidate
    return None


def read_table(path: Path, n_columns: int, what: str, delimiter: str | None = ",",
               ns_stamps: bool = False,
               words: dict[int, tuple[str, ...]] | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray | None]:
    """Numeric rows of a text table (``#`` lines are comments), checked line by line.

    Args:
        ns_stamps: the first column is an integer nanosecond stamp; it is also returned exactly as
            int64 (a float64 keeps only ≈ 256 ns of a 1.4e18 ns stamp).
        words: column index → the words that column may hold; the value returned is the word's index.

    Returns:
        (values (N, n_columns) float, line numbers (N,) 1-based, int64 stamps (N,) or None).
    """
    path = Path(path)
    if not path.is_file():
        raise DatasetError(f"{what}: no file at {path}")
    rows: list[list[float]] = []
    lines: list[int] = []
    stamps: list[int] = []
    started = False  # a header may follow blank lines
    try:
        with _open_text(path) as f:
            for number, line in enumerate(f, start=1):
                text = line.strip()
                if not text or text.startswith("#"):
                    continue
                header, started = not started and not (text[0].isdigit() or text[0] in "+-."), True
                if header:
                    continue
                fields = text.split(delimiter) if delimiter else text.split()
                if len(fields) != n_columns:
                    raise DatasetError(f"{path}:{number}: {what} needs {n_columns} columns, "
                                       f"found {len(fields)}: {text[:80]!r}")
                for column, allowed in (words or {}).items():
                    word = fields[column].strip()
                    if word not in allowed:
                        raise DatasetError(f"{path}:{number}: {what} column {column + 1} must be one of "
                                           f"{', '.join(allowed)}, got {word!r}")
                    fields[column] = str(allowed.index(word))
                try:
                    values = [float(x) for x in fields]
                    if ns_stamps:
                        stamps.append(int(fields[0]))
                except ValueError:
                    kind = "an integer nanosecond stamp first (seconds? Wrong unit?)" if ns_stamps else "numbers"
                    raise DatasetError(f"{path}:{number}: {what} expects {kind}, got {text[:80]!r}") from None
                if not all(map(math.isfinite, values)):
                    raise DatasetError(f"{path}:{number}: {what} has NaN or inf: {text[:80]!r}")
                rows.append(values)
                lines.append(number)
    except (OSError, EOFError, UnicodeDecodeError, zlib.error) as exc:  # bad gzip, truncated, binary, unreadable
        raise DatasetError(f"{path}: {what} cannot be read: {_read_failure(path, exc)}") from None
    if len(rows) < 2:
        raise DatasetError(f"{path}: {what} has {len(rows)} data rows; need at least 2")
    if ns_stamps and not all(0 <= s < 2 ** 63 for s in (min(stamps), max(stamps))):
        k = next(i for i, s in enumerate(stamps) if not 0 <= s < 2 ** 63)
        raise DatasetError(f"{path}:{lines[k]}: {what} stamp {stamps[k]} is outside 0..2^63 ns (year 2262); a corrupt "
                           "row?")
    return np.array(rows), np.array(lines), np.array(stamps, dtype=np.int64) if ns_stamps else None


def _read_failure(path: Path, exc: BaseException) -> str:
    """What went wrong reading a text table, in words, with the fix."""
    if isinstance(exc, UnicodeDecodeError):
        return f"not UTF-8 text (byte {exc.start} of a line); is it a binary file?"
    if isinstance(exc, EOFError | zlib.error):
        return "the gzip stream is truncated or damaged; download or decompress it again"
    if isinstance(exc, gzip.BadGzipFile):
        return "not a gzip file despite its .gz name; rename it or compress it with gzip"
    if isinstance(exc, PermissionError):
        return "permission denied; check the file's read permissions"
    return f"{exc.strerror or exc}" if isinstance(exc, OSError) else str(exc)


def _check_stamps(path: Path, stamps: np.ndarray, lines: np.ndarray, unit: str, what: str) -> None:
    bad = np.nonzero(np.diff(stamps) <= 0)[0]
    if len(bad):
        k = bad[0] + 1
        raise DatasetError(f"{path}:{lines[k]}: {what} stamps must increase strictly; {stamps[k]} {unit} "
                           f"follows {stamps[k - 1]} {unit} (line {lines[k - 1]})")
    span = stamps[-1] - stamps[0]
    scale = 1e9 if unit == "ns" else 1.0
    if not 0.1 * scale <= span <= 1e6 * scale:
        raise DatasetError(f"{path}: {what} spans {span:g} {unit}; expected stamps in {unit} "
                           f"(0.1 s to 11 days). Wrong unit?")


def _check_unit_quaternions(path: Path, q: np.ndarray, lines: np.ndarray, order: str) -> None:
    with np.errstate(over="ignore"):  # a 1e308 entry: norm inf, not a warning
        norms = np.linalg.norm(q, axis=1)
    bad = np.nonzero(np.abs(norms - 1.0) > 0.01)[0]
    if len(bad):
        k = bad[0]
        raise DatasetError(f"{path}:{lines[k]}: quaternion ({order}) has norm {norms[k]:.4f}, expected 1; "
                           "are the columns in the right order?")


def _check_positions(path: Path, p: np.ndarray, lines: np.ndarray) -> None:
    k = int(np.argmax(np.abs(p).max(axis=1)))
    if np.abs(p[k]).max() > 1e3:
        raise DatasetError(f"{path}:{lines[k]}: position {p[k]} is over 1 km from the origin; "
                           "expected metres (millimetres?)")


def load_asl_ground_truth(path: Path, name: str = "euroc") -> Trajectory:
    """EuRoC ``state_groundtruth_estimate0/data.csv[.gz]`` (17 columns: ns, p, q wxyz, v, b_w, b_a)."""
    path = Path(path)
    a, lines, stamps = read_table(path, 17, "EuRoC ground truth", ns_stamps=True)
    _check_stamps(path, stamps, lines, "ns", "ground-truth")
    _check_positions(path, a[:, 1:4], lines)
    _check_unit_quaternions(path, a[:, 4:8], lines, "w x y z")
    t0 = int(stamps[0])
    return Trajectory((stamps - t0) * 1e-9, a[:, 1:4], a[:, 4:8], a[:, 8:11], name=name, t0_ns=t0)


def load_tum(path: Path, name: str | None = None) -> Trajectory:
    """A TUM trajectory file: ``t[s] x y z qx qy qz qw`` per line, whitespace separated."""
    path = Path(path)
    a, lines, _ = read_table(path, 8, "TUM trajectory", delimiter=None)
    _check_stamps(path, a[:, 0], lines, "s", "TUM")
    _check_positions(path, a[:, 1:4], lines)
    _check_unit_quaternions(path, a[:, 4:8], lines, "x y z w")
    t0_ns = round(a[0, 0] * 1e9)
    q_wxyz = a[:, [7, 4, 5, 6]]
    return Trajectory(a[:, 0] - a[0, 0], a[:, 1:4], q_wxyz, None, name=name or path.stem, t0_ns=t0_ns)


def ns_stamps(t0_ns: int, t: np.ndarray) -> np.ndarray:
    """(N,) int64 dataset-clock stamps [ns] of run times ``t`` [s] relative to ``t0_ns`` (rounded to whole ns)."""
    return t0_ns + np.round(np.asarray(t, float) * 1e9).astype(np.int64)


def save_tum(path: Path, t: np.ndarray, p_WB: np.ndarray, q_WB: np.ndarray, t0_ns: int = 0) -> None:
    """Write a TUM file (absolute seconds t0_ns·1e-9 + t, from the integer ns stamp so that no digit is lost to a
    float of 1.4e9 s; 9 decimals; quaternion written x y z w)."""
    seconds = [f"{s // 10**9}.{s % 10**9:09d}" for s in ns_stamps(t0_ns, t).tolist()]
    q = np.asarray(q_WB, float)
    pose = np.column_stack([np.asarray(p_WB, float), q[:, 1:4], q[:, 0]])
    rows = (" ".join([stamp, *(f"{v:.9f}" for v in row)]) for stamp, row in zip(seconds, pose.tolist(), strict=True))
    with atomic_output(path) as tmp:
        tmp.write_text("# timestamp tx ty tz qx qy qz qw\n" + "".join(r + "\n" for r in rows), encoding="utf-8")


def load_asl_imu(path: Path, t0_ns: int) -> ImuData:
    """EuRoC ``imu0/data.csv[.gz]`` (7 columns: ns, gyro xyz, accel xyz) on the clock of ``t0_ns``."""
    path = Path(path)
    a, lines, stamps = read_table(path, 7, "EuRoC IMU", ns_stamps=True)
    _check_stamps(path, stamps, lines, "ns", "IMU")
    g = np.median(np.linalg.norm(np.clip(a[:, 4:7], -1e6, 1e6), axis=1))  # (clipped: a 1e308 row cannot overflow)
    if not 3.0 < g < 30.0:
        raise DatasetError(f"{path}: median accelerometer magnitude is {g:.3g}; expected about 9.8 m/s² "
                           "(in g units? columns swapped?)")
    return ImuData((stamps - t0_ns) * 1e-9, a[:, 1:4], a[:, 4:7])


def load_sensor_yaml(path: Path) -> ImuProfile:
    """The IMU noise model in an ASL ``sensor.yaml``."""
    path = Path(path)
    try:
        doc = parse_config_text(path, path.read_text(encoding="utf-8"), kind="YAML")
    except (OSError, UnicodeDecodeError) as exc:
        raise DatasetError(f"{path}: cannot be read: {_read_failure(path, exc)}") from None
    except ValueError as exc:  # a YAML syntax error, naming the line
        raise DatasetError(str(exc)) from None
    keys = ("gyroscope_noise_density", "gyroscope_random_walk", "accelerometer_noise_density",
            "accelerometer_random_walk", "rate_hz")
    missing = [k for k in keys if not isinstance(doc, dict) or k not in doc]
    if missing:
        raise DatasetError(f"{path}: sensor.yaml lacks {', '.join(missing)}")
    try:
        return ImuProfile(name=str(doc.get("comment", path.parent.name)),
                          **{k: float(doc[k]) for k in keys + BIAS0_KEYS if k in keys or k in doc})
    except (TypeError, ValueError) as exc:
        raise DatasetError(f"{path}: {exc}") from None


@dataclass(frozen=True)
class EurocSequence:
    """A EuRoC sequence: ground truth, the raw IMU cropped to it, and the IMU's noise profile."""

    name: str
    ground_truth: Trajectory
    imu: ImuData | None
    imu_profile: ImuProfile
    ground_truth_file: Path | None = None
    ground_truth_source: str = "given"  # which of GROUND_TRUTH_PLACES, or "given"


def is_tum_file(path: Path) -> bool:
    """A TUM trajectory file by its name (``.txt`` or ``.txt.gz``); anything else is read as an ASL csv."""
    return path.suffix == ".txt" or path.name.endswith(".txt.gz")


def load_trajectory_file(path: str | Path) -> Trajectory:
    """A flight from one file, TUM (``.txt[.gz]``: t x y z qx qy qz qw) or ASL ground-truth csv (``.csv[.gz]``)."""
    path = Path(path).expanduser()
    if not path.is_file():
        raise DatasetError(f"{path}: no such trajectory file; pass a TUM .txt or an ASL ground-truth .csv")
    name = path.name.split(".")[0]
    return load_tum(path, name) if is_tum_file(path) else load_asl_ground_truth(path, name)


GROUND_TRUTH_PLACES = ("mav0/state_groundtruth_estimate0/data.csv[.gz]", "groundtruth_tum/*.txt",
                       "openvins_vicon2gt/*.csv")
"""Where ``find_ground_truth`` looks in a sequence folder, in this order: the ASL csv that EuRoC ships; a TUM file
(some copies of V1_01_easy have only ``groundtruth_tum/V1_01_easy_original.txt``: the sweep's rows score against
it); OpenVINS' vicon2gt re-estimate (an ASL-style csv)."""


def find_ground_truth(folder: str | Path) -> tuple[Path, str]:
    """(the ground-truth file of a EuRoC sequence folder, which of ``GROUND_TRUTH_PLACES`` it came from).

    In ``groundtruth_tum/`` and ``openvins_vicon2gt/`` a file named after the sequence (``NAME_original.txt``,
    ``NAME.txt``, ``NAME.csv``) wins, else the only file there. DatasetError when none is found (the places listed).
    """
    folder = Path(folder)
    root = folder.parent if folder.name == "mav0" else folder
    asl = _find(root / "mav0", "state_groundtruth_estimate0/data.csv")
    if asl is not None:
        return asl, "ASL csv"
    for sub, names, label in (("groundtruth_tum", (f"{root.name}_original.txt", f"{root.name}.txt"), "TUM"),
                              ("openvins_vicon2gt", (f"{root.name}.csv",), "vicon2gt")):
        found = _find(root / sub, *names)
        if found is None and (root / sub).is_dir():  # else the only file there
            candidates = [p for p in (root / sub).iterdir() if p.is_file()]
            found = candidates[0] if len(candidates) == 1 else None
        if found is not None:
            return found, label
    raise DatasetError(f"{root}: no ground truth found (looked for {', '.join(GROUND_TRUTH_PLACES)}); pass one "
                       "with --ground-truth FILE (ASL csv or TUM txt)")


def resolve_ground_truth_path(ground_truth: str | Path, folder: str | Path | None = None) -> Path:
    """A ``--ground-truth`` path as given: absolute, else relative to the working directory, else to the sequence
    ``folder``; DatasetError naming both places when it is in neither."""
    path = Path(ground_truth).expanduser()
    if path.is_absolute() or path.is_file() or folder is None:
        return path.absolute()
    inside = Path(folder).expanduser() / path
    if inside.is_file():
        return inside
    raise DatasetError(f"ground truth {ground_truth}: not found in the working directory ({Path.cwd()}) nor in "
                       f"the sequence folder ({folder})")


def sequence_suggestions(folder: Path) -> str:
    """`` Did you mean ...?`` for a folder whose subfolders are EuRoC sequences (a parent ``euroc/``), else ""."""
    if not folder.is_dir():
        return ""
    names = sorted(p.name for p in folder.iterdir() if (p / "mav0").is_dir())
    if not names:
        return ""
    shown = ", ".join(names[:8]) + (", ..." if len(names) > 8 else "")
    return f" It holds EuRoC sequences: did you mean one of {shown} (--sequence {folder / names[0]})?"


def load_euroc(folder: str | Path, ground_truth: str | Path | None = None) -> EurocSequence:
    """Load an EuRoC ASL sequence folder (the one holding ``mav0/``, or ``mav0`` itself).

    Args:
        folder: sequence folder.
        ground_truth: another ground-truth file to use (ASL csv or TUM txt; a relative path is looked for in the
            working directory, then in ``folder``); default: ``find_ground_truth`` (the ASL csv, then
            ``groundtruth_tum/``, then ``openvins_vicon2gt/``).
    """
    folder = Path(folder).expanduser()
    if folder.is_file():
        raise DatasetError(f"{folder} is a file, not a EuRoC sequence folder: a trajectory file replays with "
                           "--imu sim (it has no IMU), or pass the folder that holds mav0/")
    if not folder.is_dir():
        raise DatasetError(f"EuRoC sequence folder {folder} does not exist; pass the folder that holds mav0/")
    mav0 = folder if folder.name == "mav0" else folder / "mav0"
    name = (folder.parent if folder.name == "mav0" else folder).name
    if not mav0.is_dir():
        raise DatasetError(f"{folder}: no mav0/ here, so it is not a EuRoC sequence folder."
                           + (sequence_suggestions(folder) or " Pass the folder that holds mav0/."))
    if ground_truth is None:
        gt_path, source = find_ground_truth(folder)
    else:
        gt_path, source = resolve_ground_truth_path(ground_truth, folder), "given"
    gt = load_tum(gt_path, name) if is_tum_file(gt_path) else load_asl_ground_truth(gt_path, name)
    imu_path = _find(mav0, "imu0/data.csv")
    imu = None
    if imu_path is not None:
        raw = load_asl_imu(imu_path, gt.t0_ns)
        keep = (raw.t >= gt.t[0] - 1e-9) & (raw.t <= gt.t[-1] + 1e-9)
        if keep.sum() < 2:
            raise DatasetError(f"{imu_path}: the IMU does not overlap the ground truth {gt_path} in time")
        imu = raw.select(keep)
    yaml_path = mav0 / "imu0" / "sensor.yaml"
    profile = load_sensor_yaml(yaml_path) if yaml_path.is_file() else ADIS16448
    if imu is not None:
        imu = replace(imu, profile=profile)
    return EurocSequence(name, gt, imu, profile, gt_path, source)
