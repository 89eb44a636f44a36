"""Examples run as tests."""

from __future__ import annotations

import importlib.util
from pathlib import Path

import numpy as np
import pytest

EXAMPLES = Path(__file__).resolve().parents[1] / "examples"


def _load(name: str):
    spec = importlib.util.spec_from_file_location(name, EXAMPLES / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_compare_estimators_example(capsys):
    rows = _load("compare_estimators").main(["--duration-s", "15"])
    by_name = {r["estimator"]: r for r in rows}
    assert by_name["truth"]["ate_m"] < 1e-9
    assert by_name["eskf"]["ate_m"] < 0.5 < by_name["imu"]["ate_m"]  # ranges beat dead reckoning
    assert "eskf" in capsys.readouterr().out


def test_toa_error_table_example(tmp_path, quadriga_file, capsys):
    rows = _load("toa_error_table").main(["--quadriga", str(quadriga_file("V1_01_easy", "mmmagic").parents[1]),
                                          "--sequences", "V1_01_easy", "--scenarios", "mmmagic", "--detectors",
                                          "paper", "refined", "--out", str(tmp_path / "t.jsonl")])
    paper, refined = rows
    assert all(0.15 <= s <= 0.20 for s in paper["std_m"]) and refined["rms_m"] < paper["rms_m"] / 5
    out = capsys.readouterr().out
    assert "0.18 0.17 0.17 0.16 0.18" in out  # the paper's V101 mmMAGIC stds printed next to ours
    assert len((tmp_path / "t.jsonl").read_text().splitlines()) == 2


def test_paper_table_example_with_the_signal_radio(tmp_path, euroc_dir, quadriga_file, capsys):
    argv = ["--euroc", str(euroc_dir), "--quadriga", str(quadriga_file("V1_01_easy", "mmmagic").parents[1]),
            "--sequences", "V1_01_easy", "--imu", "real", "--scenarios", "mmmagic", "--bs", "5", "--radio", "signal",
            "--detectors", "refined", "--out", str(tmp_path / "e"), "--rrd-dir", str(tmp_path / "rrd")]
    (row,) = _load("paper_table").main(argv)
    assert row["detector"] == "refined" and row["ate_m"] < 0.05
    from toa5g._store import read_records

    (record,) = read_records(tmp_path / "e" / "records.jsonl")  # the sweep's folder
    (rrd,) = (tmp_path / "rrd").iterdir()  # one recording per run, named by the sweep's run id
    assert rrd.name == f"{record['run_id']}.rrd" and record["spec"]["channel"].endswith("mmMAGIC_Indoor_LOS.npz")
    assert "signal/refined/quadriga" in capsys.readouterr().out
    (again,) = _load("paper_table").main(argv)  # a rerun reads the finished row back
    assert again == row and len((tmp_path / "e" / "records.jsonl").read_text().splitlines()) == 1


def test_paper_table_example_over_seeds_with_options(tmp_path, euroc_dir, capsys):
    argv = ["--euroc", str(euroc_dir), "--sequences", "V2_02_medium", "--imu", "real", "--scenarios", "mmmagic",
            "--bs", "5", "--seeds", "0", "1", "--option", "zupt=true", "--out", str(tmp_path / "s")]
    rows = _load("paper_table").main(argv)
    assert [r["seed"] for r in rows] == [0, 1] and all(r["options"] == "zupt=true" for r in rows)
    assert rows[0]["ate_m"] != rows[1]["ate_m"]  # the seed reaches the radio
    assert all(r["zero_velocity_updates"] > 0 for r in rows)  # the pad phases of the real flight are found
    summary = capsys.readouterr().out.split("| seeds |")[1]
    mean = np.mean([r["ate_smoothed_m"] for r in rows])
    assert "| eskf (zupt=true) | 2 |" in summary and f"{mean:.3f} ± " in summary


def test_hover_estimators_example_writes_to_the_results_folder_not_the_source_tree(tmp_path, monkeypatch, capsys):
    import toa5g

    monkeypatch.setenv("TOA5G_RESULTS_DIR", str(tmp_path / "results"))
    rows = _load("hover_estimators").main(["--seconds", "8", "--scenarios", "mmmagic", "--estimators", "truth",
                                           "eskf"])
    assert len((tmp_path / "results" / "hover.jsonl").read_text().splitlines()) == 2
    monkeypatch.delenv("TOA5G_RESULTS_DIR")
    monkeypatch.setenv("XDG_DATA_HOME", str(tmp_path / "data"))
    assert toa5g.results_dir() == tmp_path / "data" / "toa5g" / "results"
    for example in EXAMPLES.glob("*.py"):  # every example's default output is that folder
        assert 'REPO / "results"' not in example.read_text(), example.name
    by = {r["estimator"]: r for r in rows}
    assert by["truth"]["rms_pos_err_settled_m"] < 0.02 and not by["eskf"]["terminated"]
    assert "| mmmagic | eskf | 0 |" in capsys.readouterr().out


def test_track_estimators_example(tmp_path, sequences, capsys):
    folder, gt = sequences["V1_01_easy"]
    rows = _load("track_estimators").main(["--reference", str(folder), "--ground-truth", str(gt), "--seconds", "10",
                                           "--scenarios", "mmmagic", "--estimators", "truth", "eskf",
                                           "--gain", "max_jump_rate_mps=2", "--out", str(tmp_path / "t.jsonl")])
    by = {r["estimator"]: r for r in rows}
    assert by["truth"]["rms_pos_err_settled_m"] < 0.05 and by["truth"]["ate_m"] == 0.0
    assert by["eskf"]["gains"]["max_jump_rate_mps"] == 2.0
    assert not by["eskf"]["terminated"] and by["eskf"]["ate_m"] > 0.0
    assert "| mmmagic | eskf | 0 | 10.0 |" in capsys.readouterr().out
    assert len((tmp_path / "t.jsonl").read_text().splitlines()) == 2


def test_random_rollout_example(capsys):
    rows = _load("random_rollout").main(["--episodes", "2", "--seconds", "3"])
    assert len(rows) == 2 and all(r["steps"] <= 300 for r in rows)
    for r in rows:  # the reward terms add up to the return
        assert sum(r["terms"].values()) == pytest.approx(r["return"])
    (zero,) = _load("random_rollout").main(["--policy", "zero", "--episodes", "1", "--seconds", "3"])
    assert zero["steps"] == 300 and not zero["terminated"]  # zero setpoints hover to the time limit
    assert "episode 1:" in capsys.readouterr().out


def test_static_cell_limit_example(capsys):
    rows = _load("static_cell_limit").main(["--scenarios", "mmmagic", "--bs", "3", "5", "--draws", "30",
                                            "--points", "60000"])
    three, five = rows
    assert 0.1 < five["rms_horizontal_m"] < 0.35 < five["rms_vertical_m"]  # the shells are nearly vertical
    assert five["rms_m"] < three["rms_m"]
    assert "| mmmagic | 5 | 0.610 |" in capsys.readouterr().out


def test_deployment_table_example(tmp_path, capsys):
    rows = _load("deployment_table").main(["--pairs", "builtin:circle=lab", "--estimators", "eskf", "--seconds", "8",
                                           "--out", str(tmp_path / "d.jsonl")])
    lab, paper = rows
    assert lab["deployment"] == "lab" and paper["deployment"] == "paper:5" and paper["nlos_fraction"] == 0.0
    assert lab["nlos_fraction_per_bs"][0] == 1.0 and lab["eskf_ate_m"] > paper["eskf_ate_m"]
    assert "| circle | lab | 20 % | 1.00 0.00 0.00 0.00 0.00 |" in capsys.readouterr().out
    assert (tmp_path / "lab.json").is_file() and len((tmp_path / "d.jsonl").read_text().splitlines()) == 2


def test_ray_rollouts_example_gives_the_same_bytes_on_ray_and_locally(tmp_path, capsys):
    pytest.importorskip("ray", reason='the Ray backend is an optional extra: pip install "toa5g[ray]"')
    example = _load("ray_rollouts")
    argv = ["--workers", "2", "--envs-per-worker", "2", "--steps", "40", "--seconds", "0.25", "--policy", "random",
            "--seed", "3"]
    on_ray = example.main([*argv, "--out", str(tmp_path / "r.npz")])
    here = example.main([*argv, "--local"])
    assert on_ray["obs"].shape == (41, 4, 19) and on_ray["reward"].shape == (40, 4)
    assert on_ray.keys() == here.keys() and all(on_ray[k].tobytes() == here[k].tobytes() for k in here)
    assert (on_ray["terminated"] | on_ray["truncated"]).sum() >= 4  # 25-step episodes: every vehicle autoresets
    saved = np.load(tmp_path / "r.npz")
    assert all(np.array_equal(saved[k], here[k]) for k in here)
    assert "4 vehicles (2 workers × 2)" in capsys.readouterr().out
    with pytest.raises(SystemExit):
        example.main(["--workers", "0", "--local"])
    held = ["--workers", "2", "--envs-per-worker", "2", "--steps", "60", "--seconds", "0.25", "--local"]
    batched, sync = example.main(held), example.main([*held, "--vectorization", "sync"])  # the batched env's workers
    assert all(batched[k].tobytes() == sync[k].tobytes() for k in sync)  # are SyncVectorEnv's, bit for bit


def test_the_rl_example_trains_and_evaluates_where_stable_baselines3_is_installed(tmp_path, capsys):
    pytest.importorskip("stable_baselines3")  # the optional [rl] extra: not part of the default install
    rows = _load("rl_hover").main(["--timesteps", "512", "--envs", "1", "--eval-episodes", "1", "--seconds", "3",
                                   "--out", str(tmp_path)])
    assert [r["policy"].split(" ")[0] for r in rows] == ["controller", "PPO", "PPO"]
    assert {p.name for p in tmp_path.iterdir()} == {"ppo_truth.zip", "ppo_estimate.zip"}
    assert "| controller alone (zero actions) |" in capsys.readouterr().out
