"""Trajectory metrics: properties, and a cross-check against evo (optional, GPL, test-only)."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from toa5g.estimators import (
    associate,
    ate,
    ate_se3,
    quat_exp,
    quat_mul,
    quat_to_rot,
    rmse_xyz,
    rpe,
    timing_stats,
    umeyama_se3,
)


def _random_trajectory(n=400, seed=0):
    rng = np.random.default_rng(seed)
    p = np.cumsum(rng.normal(0, 0.05, (n, 3)), axis=0)
    q = quat_exp(np.cumsum(rng.normal(0, 0.02, (n, 3)), axis=0))
    return p, q


def _noisy(p, q, seed=1):
    rng = np.random.default_rng(seed)
    return p + rng.normal(0, 0.1, p.shape), quat_mul(q, quat_exp(rng.normal(0, 0.01, p.shape)))


def test_ate_and_axes():
    p, _ = _random_trajectory()
    offset = np.array([0.3, -0.4, 0.0])
    assert ate(p + offset, p) == pytest.approx(0.5)
    assert rmse_xyz(p + offset, p) == pytest.approx([0.3, 0.4, 0.0])


@settings(max_examples=50, deadline=None)
@given(st.lists(st.floats(-3, 3), min_size=3, max_size=3), st.lists(st.floats(-10, 10), min_size=3, max_size=3))
def test_se3_alignment_removes_a_rigid_motion(rotvec, shift):
    p, _ = _random_trajectory()
    R = quat_to_rot(quat_exp(np.array(rotvec)))
    moved = p @ R.T + np.array(shift)
    R_est, t_est = umeyama_se3(moved, p)
    assert np.allclose(moved @ R_est.T + t_est, p, atol=1e-8)
    assert ate_se3(moved, p) < 1e-8


def test_rpe_of_identical_trajectories_is_zero_and_delta_is_reported():
    p, q = _random_trajectory()
    r = rpe(p, q, p, q, delta=5)
    assert r.translation_rmse_m == pytest.approx(0.0, abs=1e-12) and r.rotation_rmse_deg < 1e-6
    assert (r.delta, r.delta_unit, r.n_pairs) == (5, "frames", 79)
    with pytest.raises(ValueError, match="delta"):
        rpe(p, q, p, q, delta=0)


def test_associate_nearest_within_tolerance():
    i, j = associate(np.array([0.0, 0.104, 0.3]), np.array([0.0, 0.1, 0.2]), max_diff=0.01)
    assert i.tolist() == [0, 1] and j.tolist() == [0, 1]
    with pytest.raises(ValueError, match="within max_diff"):
        associate(np.array([5.0]), np.array([0.0, 1.0]))


def test_timing_stats_in_ms():
    s = timing_stats(np.array([1e-3, 2e-3, 3e-3]))
    assert s["median_ms"] == pytest.approx(2.0) and s["n"] == 3


def test_metrics_match_evo():
    pytest.importorskip("evo", reason="evo is an optional test dependency (pip install -e .[test])")
    from evo.core import metrics
    from evo.core.trajectory import PoseTrajectory3D

    p_ref, q_ref = _random_trajectory()
    p_est, q_est = _noisy(p_ref, q_ref)
    stamps = np.arange(len(p_ref)) * 0.005
    ref = PoseTrajectory3D(positions_xyz=p_ref, orientations_quat_wxyz=q_ref, timestamps=stamps)
    est = PoseTrajectory3D(positions_xyz=p_est, orientations_quat_wxyz=q_est, timestamps=stamps)

    ape = metrics.APE(metrics.PoseRelation.translation_part)
    ape.process_data((ref, est))
    assert ate(p_est, p_ref) == pytest.approx(ape.get_statistic(metrics.StatisticsType.rmse), abs=1e-6)

    for delta in (1, 10):
        r = rpe(p_est, q_est, p_ref, q_ref, delta=delta)
        for relation, ours in ((metrics.PoseRelation.translation_part, r.translation_rmse_m),
                               (metrics.PoseRelation.rotation_angle_deg, r.rotation_rmse_deg)):
            m = metrics.RPE(relation, delta=delta, delta_unit=metrics.Unit.frames)
            m.process_data((ref, est))
            assert ours == pytest.approx(m.get_statistic(metrics.StatisticsType.rmse), abs=1e-6)

    aligned = PoseTrajectory3D(positions_xyz=p_est, orientations_quat_wxyz=q_est, timestamps=stamps)
    aligned.align(ref)
    ape = metrics.APE(metrics.PoseRelation.translation_part)
    ape.process_data((ref, aligned))
    assert ate_se3(p_est, p_ref) == pytest.approx(ape.get_statistic(metrics.StatisticsType.rmse), abs=1e-6)
