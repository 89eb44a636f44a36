"""The replay run and the ``toa5g`` command line."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest

from toa5g.cli import main
from toa5g.env import ReplayConfig, load_tum, run_replay
from toa5g.estimators import Eskf, InitialState

REQUIRED_KEYS = {"sequence", "imu", "scenario", "bs", "radio", "estimator", "seed", "duration_s", "wall_s", "ate_m",
                 "ate_se3_m", "rmse_xyz_m", "rpe_t_m", "rpe_r_deg", "rpe_delta", "timing", "version"}


def test_cli_default_run_writes_json_and_tum(tmp_path, capsys):
    js, tum = tmp_path / "r.json", tmp_path / "r.txt"
    assert main(["replay", "--duration-s", "20", "--json", str(js), "--traj-out", str(tum)]) == 0
    out = capsys.readouterr().out
    assert "ATE" in out and "lissajous" in out
    summary = json.loads(js.read_text())
    assert REQUIRED_KEYS <= set(summary)
    assert summary["timing"]["predict"]["median_ms"] > 0 and summary["timing"]["update"]["n"] > 0
    assert 0.0 < summary["ate_m"] < 0.5
    assert len(load_tum(tum)) == summary["n_poses"]


def test_no_arguments_runs_the_builtin_default():
    proc = subprocess.run([sys.executable, "-m", "toa5g.cli"], capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr
    assert "imu=sim | mmmagic | 5 BS | radio=quantized" in proc.stdout and "estimator=eskf" in proc.stdout


@pytest.mark.parametrize(("argv", "message"), [
    (["replay", "--estimator", "eskff"], "Did you mean 'eskf'"),
    (["replay", "--sequence", "/no/such/folder"], "does not exist"),
    (["replay", "--sequence", "builtin:circel"], "Did you mean 'circle'"),
    (["replay", "--imu", "real"], "needs a EuRoC sequence"),
])
def test_cli_errors_are_clear(argv, message, capsys):
    with pytest.raises(SystemExit) as exc:
        main(argv)
    assert exc.value.code == 2
    assert message in capsys.readouterr().err


def test_same_seed_same_numbers_other_seed_other_numbers():
    runs = [run_replay(ReplayConfig(duration_s=10, seed=s)).summary for s in (3, 3, 4)]
    assert runs[0]["ate_m"] == runs[1]["ate_m"] and runs[0]["rpe_t_m"] == runs[1]["rpe_t_m"]
    assert runs[0]["ate_m"] != runs[2]["ate_m"]


def test_a_user_estimator_object_can_be_passed():
    cfg = ReplayConfig(sequence="builtin:circle", duration_s=10)
    k = InitialState(t=0.0, p_WB=[0.0, 1.5, 1.2], q_WB=[1.0, 0, 0, 0])
    result = run_replay(cfg, estimator=Eskf(k))
    assert result.summary["estimator"] == "Eskf" and np.isfinite(result.summary["ate_m"])


@pytest.mark.parametrize("imu", ["real", "sim"])
def test_euroc_replay_beats_the_paper_eskf(sequences, imu):
    """mmMAGIC, 5 BS, quantized ranges: at or below the paper's ESKF ATE (0.340 / 0.879 / 0.605 m)."""
    paper = {"V1_01_easy": 0.340, "V1_03_difficult": 0.879, "V2_02_medium": 0.605}
    for name, (folder, gt) in sequences.items():
        s = run_replay(ReplayConfig(sequence=str(folder), ground_truth=gt and str(gt), imu=imu)).summary
        assert s["ate_m"] <= paper[name], (name, s["ate_m"])
        assert s["sequence"] == name and s["duration_s"] > 100
