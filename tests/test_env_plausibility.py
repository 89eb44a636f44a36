"""Plausibility checks: the shared sequences are clean, and each classic file mistake is caught with its cause."""

from __future__ import annotations

import gzip
import shutil
from pathlib import Path

import numpy as np
import pytest

from toa5g.cli import main
from toa5g.env import DatasetError, ReplayConfig, SplineMotion, load_euroc, run_replay
from toa5g.env._plausibility import check_sequence


def test_the_three_shared_sequences_are_clean(sequences, capsys):
    for name, (folder, gt) in sequences.items():
        seq = load_euroc(folder, gt)
        findings = check_sequence(seq.ground_truth, seq.imu, SplineMotion(seq.ground_truth), name)
        assert [f.level for f in findings] == ["ok"] * 5, findings
    folder, gt = sequences["V1_01_easy"]
    assert main(["check", str(folder), "--ground-truth", str(gt)]) == 0
    assert "clean: 0 errors" in capsys.readouterr().out


def _copy(folder: Path, tmp_path: Path) -> Path:
    """A copy of a sequence's mav0 IMU and ASL ground truth (the files the corruptions edit)."""
    out = tmp_path / folder.name
    for sub in ("imu0", "state_groundtruth_estimate0"):
        shutil.copytree(folder / "mav0" / sub, out / "mav0" / sub)
    return out


def _edit_csv(path: Path, columns: slice, change) -> None:
    """Rewrite ``path`` (the ``.gz`` beside it if that is what the copy holds) with ``change`` applied to columns."""
    packed = path.with_name(path.name + ".gz")
    if packed.is_file():
        path.write_bytes(gzip.decompress(packed.read_bytes()))
        packed.unlink()
    lines = path.read_text().splitlines()
    head, rows = lines[0], np.array([[float(x) for x in line.split(",")] for line in lines[1:]])
    stamps = [line.split(",")[0] for line in lines[1:]]
    rows[:, columns] = change(rows[:, columns])
    body = [",".join([s, *(f"{x:.9g}" for x in r[1:])]) for s, r in zip(stamps, rows, strict=True)]
    path.write_text("\n".join([head, *body]) + "\n")


@pytest.mark.parametrize(("file", "columns", "change", "message"), [
    ("imu0", slice(1, 4), np.degrees, "it is in deg/s; multiply the gyro columns by π/180"),
    ("imu0", slice(1, 4), lambda w: w[:, [1, 0, 2]], "the gyro's x axis follows the ground truth's y rate"),
    ("imu0", slice(1, 4), lambda w: w * [1, 1, -1], "the gyro's z axis follows the ground truth's -z rate"),
    ("imu0", slice(4, 7), lambda a: a / 9.81, r"magnitude is 1.01; expected about 9.8 m/s² \(in g units"),
    ("state_groundtruth_estimate0", slice(4, 8), lambda q: q[:, [1, 2, 3, 0]], "quaternion columns in the wrong order"),
    ("state_groundtruth_estimate0", slice(1, 4), lambda p: p + (np.arange(len(p)) == 3000)[:, None] * [500.0, 0, 0],
     "moves 500.* m between"),
])
def test_each_classic_mistake_is_one_error_naming_its_cause(sequences, tmp_path, capsys, file, columns, change,
                                                           message):
    folder = _copy(sequences["V2_02_medium"][0], tmp_path)
    _edit_csv(folder / "mav0" / file / "data.csv", columns, change)
    with pytest.raises(DatasetError, match=message):
        run_replay(ReplayConfig(sequence=str(folder), imu="real", duration_s=20))
    if file == "imu0" and columns.start == 4:  # refused as the file is read: one error line, exit 2
        with pytest.raises(SystemExit, match="2"):
            main(["check", str(folder)])
        return
    assert main(["check", str(folder)]) == 1
    assert "FAILED: 1 errors" in capsys.readouterr().out


def _reorder_tum(src: Path, dst: Path, order: list[int]) -> Path:
    """``src`` (TUM) with its quaternion columns (qx qy qz qw) reordered by ``order``."""
    rows = [line.split() for line in src.read_text().splitlines() if line.strip() and not line.startswith("#")]
    dst.write_text("".join(" ".join(r[:4] + [r[4 + i] for i in order]) + "\n" for r in rows))
    return dst


def test_a_trajectory_file_without_imu_is_checked_by_its_thrust_axis(sequences, tmp_path, capsys):
    tum = sequences["V1_01_easy"][1]
    assert main(["check", str(tum)]) == 0
    assert "ok       thrust axis" in capsys.readouterr().out
    wxyz = _reorder_tum(tum, tmp_path / "wxyz.txt", [3, 0, 1, 2])  # qw qx qy qz where TUM wants qx qy qz qw
    assert main(["check", str(wxyz)]) == 1
    assert "look like w x y z order" in capsys.readouterr().out
    with pytest.raises(DatasetError, match=r"wxyz.txt: .*look like w x y z order"):
        run_replay(ReplayConfig(sequence=str(wxyz), duration_s=20))
