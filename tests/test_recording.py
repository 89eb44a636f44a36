"""Offline Rerun recordings: replay, hover and Gymnasium episodes; verified, read back, and inert."""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from toa5g.env import ReplayConfig, run_replay


def _rerun_cli() -> str:
    exe = Path(sys.executable).with_name("rerun")
    return str(exe) if exe.exists() else shutil.which("rerun") or pytest.skip("no rerun CLI")


def _verify(*paths: Path) -> None:
    out = subprocess.run([_rerun_cli(), "rrd", "verify", *map(str, paths)], capture_output=True, text=True)
    assert out.returncode == 0, out.stderr


def _chunks(path: Path) -> dict[str, list]:
    from rerun.chunk import RrdReader

    by_entity: dict[str, list] = {}
    for chunk in RrdReader(path).store().stream():
        by_entity.setdefault(chunk.entity_path, []).append(chunk)
    return by_entity


def _rows(chunks: dict[str, list], entity: str) -> int:
    return sum(c.num_rows for c in chunks[entity])


def _text_of(chunks: dict[str, list], entity: str, column: str) -> str:
    (chunk,) = chunks[entity]
    batch = chunk.to_record_batch()
    return str(batch.column(batch.schema.names.index(column))[0][0])


def test_replay_recording_verifies_reads_back_and_changes_nothing(tmp_path):
    config = ReplayConfig(duration_s=10.0, seed=3)
    plain = run_replay(config)
    path = tmp_path / "replay.rrd"
    recorded = run_replay(config, record_path=path)
    assert recorded.summary["ate_m"] == plain.summary["ate_m"] and np.array_equal(recorded.p_WB, plain.p_WB)
    _verify(path)
    chunks = _chunks(path)
    for entity in ("/world/room", "/world/room/floor", "/world/bs", "/world/truth/path", "/world/eskf/path",
                   "/world/eskf/smoothed", "/world/truth/body", "/world/eskf/body", "/world/eskf/covariance",
                   "/world/eskf/ranges", "/plots/error/eskf/x", "/plots/error/eskf/running_ate",
                   "/plots/consistency/eskf/nees_position", "/plots/range/bs1", "/plots/residual/eskf/bs5",
                   "/plots/imu/gyro/x", "/plots/imu/accel/z", "/log", "/run/eskf", "/run/eskf/config"):
        assert entity in chunks, entity
    n_poses, n_epochs = len(plain.t), len({z.t for z in plain.measurements})
    assert _rows(chunks, "/world/eskf/body") == _rows(chunks, "/plots/error/eskf/x") == n_poses
    assert _rows(chunks, "/world/eskf/ranges") == _rows(chunks, "/world/eskf/covariance") == n_epochs
    assert _rows(chunks, "/plots/range/bs1") == sum(z.bs_id == 0 for z in plain.measurements)
    stored = json.loads(_text_of(chunks, "/run/eskf/config", "config_json"))
    assert stored == json.loads(json.dumps(plain.summary["config"]))
    assert "replay finished: ATE" in _text_of(chunks, "/log", "TextLog:text")


def test_env_episodes_are_recorded_one_file_each(tmp_path):
    import gymnasium as gym

    import toa5g  # noqa: F401

    env = gym.make("ToA5GHover-v0", episode_s=1.0, record_path=tmp_path / "hover.rrd")
    steps = 0
    for episode in range(2):
        env.reset(seed=episode)
        while True:
            steps += 1
            _, _, terminated, truncated, _ = env.step(np.zeros(4, np.float32))
            if terminated or truncated:
                break
    env.close()
    files = [tmp_path / "hover.rrd", tmp_path / "hover-ep1.rrd"]
    assert env.unwrapped.recordings == files
    _verify(*files)
    chunks = _chunks(files[1])
    assert _rows(chunks, "/plots/reward/eskf/position") == _rows(chunks, "/world/truth/body") == steps // 2 == 100
    assert {"/plots/reward/eskf/alive", "/plots/reward/eskf/velocity", "/plots/reward/eskf/action",
            "/plots/imu/gyro/x", "/world/eskf/ranges"} <= set(chunks)
    assert "episode ended: time limit" in _text_of(chunks, "/log", "TextLog:text")
    assert json.loads(_text_of(chunks, "/run/eskf/config", "config_json"))["episode"] == 1


def test_recording_paths_are_checked_and_the_cli_writes_one(tmp_path, capsys):
    from toa5g.cli import main
    from toa5g.env import ToA5GHoverEnv

    with pytest.raises(ValueError, match=r"\.rrd"):
        ToA5GHoverEnv(record_path=tmp_path / "x.txt")
    path = tmp_path / "h.rrd"
    assert main(["hover", "--estimator", "truth", "--seconds", "2", "--rrd", str(path)]) == 0
    assert path.stat().st_size > 0 and f"recording: {path}" in capsys.readouterr().out
    _verify(path)


def test_a_diverging_replay_still_leaves_its_recording(tmp_path):
    from toa5g.estimators import StateEstimate

    class DivergesAtOneSecond:
        t = 0.0

        def __init__(self, threshold: float = 1.0):
            self.threshold = threshold

        def process(self, message):
            self.t = message.t

        def estimate(self):
            p = np.zeros(3) if self.t < self.threshold else np.full(3, np.nan)
            return StateEstimate(self.t, p, np.array([1.0, 0, 0, 0]), np.zeros(3), np.zeros(3), np.zeros(3), None)

    path = tmp_path / "diverged.rrd"
    with pytest.raises(FloatingPointError, match="non-finite pose"):
        run_replay(ReplayConfig(duration_s=3.0), estimator=DivergesAtOneSecond(), record_path=path)
    _verify(path)
    chunks = _chunks(path)
    assert 150 <= _rows(chunks, "/world/truth/body") <= 201  # the finite part, up to the first bad estimate
    assert "diverged" in _text_of(chunks, "/log", "TextLog:text")
    early = tmp_path / "at_once.rrd"  # non-finite from the first estimate: the scene and the event remain
    with pytest.raises(FloatingPointError):
        run_replay(ReplayConfig(duration_s=3.0), estimator=DivergesAtOneSecond(threshold=-1.0), record_path=early)
    _verify(early)
    assert "/world/bs" in _chunks(early) and "/world/truth/body" not in _chunks(early)


def test_runs_that_differ_only_in_the_estimator_share_one_recording(tmp_path):
    from rerun.chunk import RrdReader

    ids, entities = [], set()
    for name in ("eskf", "ekf"):
        path = tmp_path / f"{name}.rrd"
        run_replay(ReplayConfig(duration_s=4.0, estimator=name), record_path=path)
        (entry,) = RrdReader(path).recordings()
        ids.append(entry.recording_id)
        entities |= set(_chunks(path))
    assert ids[0] == ids[1]  # `rerun eskf.rrd ekf.rrd` opens one recording with both estimators
    assert {"/world/eskf/path", "/world/ekf/path", "/plots/error/eskf/norm", "/plots/error/ekf/norm"} <= entities
