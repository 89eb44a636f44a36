"""The replay run and the ``toa5g`` command line."""

from __future__ import annotations

import json
import re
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
    assert "imu=sim | paper:5 | mmmagic | 5 BS | radio=quantized" in proc.stdout and "estimator=eskf" in proc.stdout


@pytest.mark.parametrize(("argv", "message"), [
    (["replay", "--estimator", "eskff"], "Did you mean 'eskf'"),
    (["replay", "--sequence", "/no/such/folder"], "does not exist"),
    (["replay", "--sequence", "builtin:circel"], "Did you mean 'circle'"),
    (["replay", "--imu", "real"], "needs a EuRoC sequence"),
    (["replay", "--estimator", "graph", "--option", "lagg=2"], "unknown graph option 'lagg'"),
    (["replay", "--option", "gate"], "KEY=VALUE"),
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


def test_signal_radio_on_a_builtin_trajectory(capsys):
    assert main(["replay", "--radio", "signal", "--detector", "refined", "--duration-s", "10"]) == 0
    out = capsys.readouterr().out
    assert "radio=signal/refined on model" in out
    s = run_replay(ReplayConfig(radio="signal", detector="paper", duration_s=10)).summary
    assert s["detector"] == "paper" and s["channel"] == "model"
    assert s["range_sigma_m"] == pytest.approx(0.176, abs=1e-3)
    assert 0.10 < s["range_error"]["rms_m"] < 0.25  # one-sample quantization at 400 MHz
    assert s["n_ranges"] == 5 * 51


def test_signal_radio_on_stored_channels(sequences, quadriga_file):
    folder, gt = sequences["V1_01_easy"]
    cfg = ReplayConfig(sequence=str(folder), ground_truth=str(gt), imu="real", radio="signal", detector="refined",
                       channel=str(quadriga_file("V1_01_easy", "mmmagic")), duration_s=30)
    s = run_replay(cfg).summary
    # 151 stored epochs in 0..30 s; the IMU stamps run 2.976 µs late, so the first and last fall outside the run
    assert s["n_ranges"] == 5 * 149
    assert s["range_error"]["rms_m"] < 0.01 and s["ate_m"] < 0.05


@pytest.mark.parametrize(("sequence", "scenario", "message"), [
    ("V1_03_difficult", "mmmagic", "another sequence"), ("V1_01_easy", "3gpp", "pick the matching --scenario")])
def test_stored_channels_that_do_not_fit_the_run_are_refused(sequence, scenario, message, sequences, quadriga_file,
                                                             capsys):
    folder, gt = sequences[sequence]
    argv = ["replay", "--sequence", str(folder), "--radio", "signal", "--scenario", scenario, "--duration-s", "5",
            "--channel", str(quadriga_file("V1_01_easy", "mmmagic"))]
    with pytest.raises(SystemExit) as exc:
        main(argv + (["--ground-truth", str(gt)] if gt else []))
    assert exc.value.code == 2 and message in capsys.readouterr().err


def test_missing_channel_file_is_a_clear_error(capsys):
    with pytest.raises(SystemExit) as exc:
        main(["replay", "--radio", "signal", "--channel", "/no/such.npz"])
    assert exc.value.code == 2 and "no such file" in capsys.readouterr().err


def test_summary_reports_smoothing_bounds_nees_and_gating():
    s = run_replay(ReplayConfig(duration_s=30, radio="gaussian")).summary
    assert s["ate_smoothed_m"] < s["ate_m"]
    assert s["bound_smooth_m"] < s["bound_filter_m"] and s["ate_m"] < 2.0 * s["bound_filter_m"]
    assert 1.0 < s["nees_mean"] < 20.0 and s["gated_ranges"] == 0 and 0.7 < s["nis_mean"] < 1.3
    paper = run_replay(ReplayConfig(duration_s=30, radio="gaussian", estimator="eskf-paper")).summary
    assert paper["ate_smoothed_m"] is None and paper["estimator"] == "eskf-paper" and 0.7 < paper["nis_mean"] < 1.3
    ekf = run_replay(ReplayConfig(duration_s=30, radio="gaussian", estimator="ekf")).summary
    assert 0.7 < ekf["nis_mean"] < 1.3
    graph = run_replay(ReplayConfig(duration_s=10, radio="gaussian", estimator="graph")).summary
    assert graph["nis_mean"] is None  # the graph has no innovation sequence


def test_cli_estimator_options(capsys):
    from toa5g.cli import parse_options

    assert parse_options(["lag_s=2.5", "robust=huber", "estimate_bs=true", "gate_chi2=none", "n=3"]) == {
        "lag_s": 2.5, "robust": "huber", "estimate_bs": True, "gate_chi2": None, "n": 3}
    assert main(["replay", "--estimator", "graph", "--option", "lag_s=2", "--duration-s", "10"]) == 0
    assert "solves" in capsys.readouterr().out


def test_a_diverged_estimate_is_a_clear_error_not_a_nan_summary():
    from toa5g.estimators import StateEstimate

    class Broken:
        def process(self, message):
            self.t = message.t

        def estimate(self):
            nan = np.full(3, np.nan)
            return StateEstimate(0.0, nan, np.array([1.0, 0, 0, 0]), nan, nan, nan, None)

    with pytest.raises(FloatingPointError, match="non-finite pose"):
        run_replay(ReplayConfig(duration_s=2), estimator=Broken())


@pytest.mark.parametrize(("flag", "path", "message"), [
    ("--json", "missing/run.json", "the folder .*missing does not exist"),
    ("--json", ".", "is a directory"),
    ("--rrd", "run.txt", "expected a file name ending in .rrd"),
    ("--traj-out", "missing/est.txt", "does not exist; create it first"),
])
def test_output_paths_are_checked_before_the_run(tmp_path, capsys, flag, path, message):
    with pytest.raises(SystemExit) as exit_info:
        main(["replay", "--duration-s", "60", flag, str(tmp_path / path)])
    assert exit_info.value.code == 2
    err = capsys.readouterr().err
    assert re.search(message, err) and "Traceback" not in err and "ATE" not in capsys.readouterr().out


def test_outputs_are_renamed_into_place_complete(tmp_path):
    from toa5g.radio import atomic_output, write_text_atomic

    target = tmp_path / "r.json"
    write_text_atomic(target, "{}\n")
    with pytest.raises(RuntimeError), atomic_output(target) as tmp:
        tmp.write_text('{"half": ')
        raise RuntimeError("the run failed while writing")
    assert target.read_text() == "{}\n" and sorted(p.name for p in tmp_path.iterdir()) == ["r.json"]


def test_yes_no_on_off_options_are_booleans_and_a_closed_pipe_is_quiet():
    from toa5g._options import parse_options

    assert parse_options(["quantization_aware=no", "zupt=Yes", "a=off", "b=ON"]) == {
        "quantization_aware": False, "zupt": True, "a": False, "b": True}
    proc = subprocess.run(f"{sys.executable} -m toa5g.cli sweep --sequences builtin:circle --imu sim "
                          f"--estimators eskf,graph --seeds 0,1,2,3 --out /nonexistent --dry-run | head -1",
                          shell=True, capture_output=True, text=True, timeout=300)
    assert proc.stdout.count("\n") == 1 and proc.stderr == ""


@pytest.mark.parametrize("value", ["inf", "1e12", "nan", "-3"])
def test_impossible_durations_are_one_line_not_an_allocation(value, capsys):
    with pytest.raises(SystemExit) as exit_info:
        main(["replay", "--duration-s", value])
    assert exit_info.value.code == 2 and "duration_s must be in (0, 86400] s" in capsys.readouterr().err


def test_nees_takes_out_a_constant_ground_truth_attitude_offset():
    """Errors drawn from the covariance give NEES ≈ 6; a ground truth rotated 3° in its body frame (a hand-eye
    calibration error) inflates the raw NEES many times, and the offset is found and removed."""
    from toa5g.env._replay import consistency
    from toa5g.env._trajectory import Kinematics
    from toa5g.estimators import quat_exp, quat_mul

    rng = np.random.default_rng(7)
    n = 4000
    cov = np.diag(np.r_[np.full(3, 0.01 ** 2), np.full(9, 1.0), np.full(3, 0.1 ** 2)])
    q_hat = quat_exp(rng.normal(0, 0.5, (n, 3)))  # any attitudes
    p_hat = rng.normal(0, 1, (n, 3))
    dtheta, dp = rng.normal(0, 0.01, (n, 3)), rng.normal(0, 0.1, (n, 3))
    offset = np.radians(3.0) * np.array([0.6, 0.0, 0.8])
    q_true = quat_mul(quat_mul(q_hat, quat_exp(dtheta)), np.broadcast_to(quat_exp(offset[None])[0], (n, 4)))
    z = np.zeros((n, 3))
    truth = Kinematics(np.arange(n) * 0.005, p_hat + dp, z, z, q_true, np.zeros((n, 3, 3)), z, z)
    c = consistency(truth.t, [cov] * n, p_hat, q_hat, truth)
    assert 5.5 < c["nees_mean"] < 6.5 and 2.7 < c["nees_position_mean"] < 3.3 and 2.7 < c["nees_attitude_mean"] < 3.3
    assert c["nees_raw_mean"] > 30 and abs(c["attitude_offset_deg"] - 3.0) < 0.05


def test_zero_velocity_updates_by_default_only_where_the_imu_can_show_rest(sequences, capsys):
    """Real V1_03 (rotors off on the pad, then spin-up): the rest test measures the floor and fires on the pad; the
    vibrating simulated IMU is never quiet; a vibration-free one gets zupt=False from the replay."""
    folder, _ = sequences["V1_03_difficult"]
    real = run_replay(ReplayConfig(sequence=str(folder), imu="real", duration_s=8.0)).summary
    assert real["zero_velocity_updates"] > 0
    assert 0.8 < real["imu_noise"]["at_rest"]["accel"] / real["imu_noise"]["declared"]["accel"] < 1.0
    main(["replay", "--sequence", str(folder), "--imu", "real", "--duration-s", "8"])
    assert "IMU white noise at rest: accel 1.9" in capsys.readouterr().out
    for vibration in (True, False):
        sim = run_replay(ReplayConfig(sequence=str(folder), imu="sim", duration_s=8.0, vibration=vibration)).summary
        assert sim["zero_velocity_updates"] == 0 and sim["imu_noise"]["at_rest"] is None
        assert sim["imu_noise"]["vibration_free"] is not vibration


def test_the_summary_reads_consistency_in_words_and_help_explains_the_numbers(capsys):
    from toa5g.cli import consistency_word

    assert consistency_word(6.5, 6) == "consistent" and consistency_word(14.0, 6) == "overconfident (2.3× its dof)"
    assert consistency_word(0.2, 1) == "too cautious (0.2× its dof)" and consistency_word(None, 3) == "not available"
    assert main(["replay", "--duration-s", "10", "--no-progress"]) == 0
    line = [x for x in capsys.readouterr().out.splitlines() if x.startswith("  consistency: ")]
    assert len(line) == 1 and "pose NEES " in line[0] and "; position NEES " in line[0] and "; range NIS " in line[0]
    with pytest.raises(SystemExit):
        main(["replay", "--help"])
    out = capsys.readouterr().out
    assert "what the numbers mean:" in out and "NEES       mean normalized estimation error squared" in out


def test_replay_hover_and_track_draw_their_run_with_plot(tmp_path, capsys):
    for argv in (["replay", "--duration-s", "8"], ["hover", "--seconds", "3"],
                 ["track", "--reference", "builtin:figure8", "--seconds", "3"], ["hover", "--seconds", "3",
                                                                                 "--estimator", "truth"]):
        png = tmp_path / f"{argv[0]}-{len(argv)}.png"
        assert main([*argv, "--plot", str(png), "--no-progress"]) == 0
        data = png.read_bytes()
        assert data[:8] == b"\x89PNG\r\n\x1a\n" and len(data) > 20_000, (argv, len(data))
    with pytest.raises(SystemExit) as exit_info:
        main(["replay", "--plot", str(tmp_path / "run.jpg")])
    assert exit_info.value.code == 2 and "--plot" in capsys.readouterr().err and not (tmp_path / "run.jpg").exists()


def test_hover_and_track_fly_many_seeds_at_once(tmp_path, capsys):
    """``--seeds``: every seed in the batched vector env, each row the single flight's (``fly_hovers`` /
    ``fly_tracks`` against ``fly_hover`` / ``fly_track``, bit for bit but the wall time)."""
    import dataclasses

    from toa5g.env import HoverConfig, TrackConfig, fly_hover, fly_hovers, fly_track, fly_tracks

    for config, one, many in ((HoverConfig(duration_s=4.0), fly_hover, fly_hovers),
                              (TrackConfig(duration_s=4.0, reference="builtin:figure8"), fly_track, fly_tracks)):
        rows = many(config, [3, 4, 5])
        for row, seed in zip(rows, (3, 4, 5), strict=True):
            alone = one(dataclasses.replace(config, seed=seed))
            assert {k: v for k, v in row.items() if k != "wall_s"} == {k: v for k, v in alone.items() if k != "wall_s"}
    out = tmp_path / "seeds.json"
    assert main(["hover", "--seeds", "0", "1", "2", "--seconds", "6", "--json", str(out)]) == 0
    assert [r["seed"] for r in json.loads(out.read_text())] == [0, 1, 2]
    assert "3 seeds at once" in capsys.readouterr().out
    with pytest.raises(SystemExit) as exit_info:
        main(["hover", "--seeds", "0", "1", "--rrd", str(tmp_path / "x.rrd")])
    assert exit_info.value.code == 2 and "--seeds" in capsys.readouterr().err
