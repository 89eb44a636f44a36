"""The graph's measurement kinds: pseudoranges with a clock chain, TDoA epochs, RTT as ToA (and what it refuses)."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from toa5g.env import QuadrotorPhysics, builtin_motion
from toa5g.estimators import EskfConfig, GraphConfig, ImuSample, InitialState, make_estimator
from toa5g.estimators._graph import clock_process_factor, tdoa_factor
from toa5g.estimators._registry import UnsupportedMeasurement
from toa5g.radio import SPEED_OF_LIGHT, BsLayout, RangeMeasurement, RangeModel, simulate_ranges
from toa5g.radio._clock import ClockModel, MeasurementMaker, clock_truth_at

_IMU = EskfConfig(accel_noise_density=2e-3, gyro_noise_density=1.7e-4)


def _stream(kind: str, seconds: float = 20.0, seed: int = 0):
    """A Lissajous flight with a noisy IMU and 5 Hz Gaussian mmMAGIC ranges of the paper's 5 BS, turned into
    ``kind`` epoch by epoch with a UE clock starting 1 ms off: (messages, initial state, kinematics, maker)."""
    motion = builtin_motion("lissajous", seconds)
    t = np.arange(0.0, seconds, 0.005)
    kin = motion.evaluate(t)
    imu = QuadrotorPhysics().ideal_imu(kin)
    rng = np.random.default_rng(seed)
    imu = type(imu)(imu.t, imu.w_WB_B + rng.normal(0, 2.4e-3, (len(t), 3)),
                    imu.aproper_WB_B + rng.normal(0, 0.03, (len(t), 3)))
    t_toa = np.arange(0.0, seconds, 0.2)
    p_toa = motion.evaluate(t_toa).p_WB
    layout = BsLayout.paper(5)
    ranges = simulate_ranges(t_toa, p_toa, layout, "mmmagic", RangeModel(kind="gaussian"), rng)
    maker = MeasurementMaker(kind, ClockModel(ue_offset0_ns=1e6), layout.names, layout.p_WA, kin.p_WB[0],
                             np.random.default_rng(seed + 100))
    k = len(layout)
    zs = [z for e in range(len(t_toa)) for z in maker(ranges[e * k:(e + 1) * k],
                                                         np.linalg.norm(p_toa[e] - layout.p_WA, axis=1))]
    msgs = [m for _, _, m in sorted([(s.t, 0, s) for s in imu.samples()] + [(z.t, 2, z) for z in zs],
                                    key=lambda x: x[:2])]
    initial = InitialState(t=0.0, p_WB=kin.p_WB[0], q_WB=kin.q_WB[0], v_WB=kin.v_WB[0])
    return msgs, initial, kin, maker


def _online(graph, msgs) -> np.ndarray:
    out = []
    for m in msgs:
        graph.process(m)
        if isinstance(m, ImuSample):
            out.append(graph.estimate().p_WB)
    return np.array(out)


def _ate(p, kin, after_s: float = 5.0) -> float:
    keep = kin.t > after_s
    return float(np.sqrt(np.mean(np.sum((p - kin.p_WB)[keep] ** 2, axis=1))))


def _fd_whitened_jacobian(factor, values, steps):
    """Central differences of ``factor``'s whitened error through each key's retraction (``steps``: per key)."""
    import gtsam

    zero = values.zeroVectors()
    cols = []
    for key, h in zip(factor.keys(), steps, strict=True):
        n = zero.at(key).size
        for j in range(n):
            out = []
            for sign in (1.0, -1.0):
                delta = gtsam.VectorValues(zero)
                step = gtsam.VectorValues()
                step.insert(key, sign * h * np.eye(n)[j])
                delta.update(step)
                out.append(factor.whitenedError(values.retract(delta)))
            cols.append((out[0] - out[1]) / (2.0 * h))
    return np.column_stack(cols)


def test_clock_process_factor_jacobians_and_whitening():
    import gtsam
    from gtsam.symbol_shorthand import C, D

    model = ClockModel()
    F, Q = model.transition(0.2)
    values = gtsam.Values()
    for key, value in ((C(0), 1e-3), (D(0), 8e-8), (C(1), 1e-3 + 1.7e-8), (D(1), 7.5e-8)):
        values.insert(key, value)
    factor = clock_process_factor((C(0), D(0), C(1), D(1)), F, Q)
    analytic, _ = factor.linearize(values).jacobian()
    numeric = _fd_whitened_jacobian(factor, values, (1e-9, 1e-12, 1e-9, 1e-12))
    assert np.allclose(analytic, numeric, rtol=1e-6, atol=1e-6 * np.abs(analytic).max())
    # the process noise drawn from Q whitens to a unit 2-D Gaussian: mean squared norm 2
    rng = np.random.default_rng(3)
    x0 = np.array([1e-3, 8e-8])
    sq = []
    for w in rng.multivariate_normal(np.zeros(2), Q, 2000):
        x1 = F @ x0 + w
        v = gtsam.Values()
        for key, value in zip((C(0), D(0), C(1), D(1)), (*x0, *x1), strict=True):
            v.insert(key, float(value))
        sq.append(float(np.sum(factor.whitenedError(v) ** 2)))
    assert np.mean(sq) == pytest.approx(2.0, rel=0.1)


def test_tdoa_factor_jacobian_and_error():
    import gtsam
    from gtsam.symbol_shorthand import X

    rng = np.random.default_rng(5)
    pose = gtsam.Pose3(gtsam.Rot3.RzRyRx(*rng.normal(0, 0.5, 3)), rng.normal(0, 2, 3))
    values = gtsam.Values()
    values.insert(X(0), pose)
    anchors, ref = BsLayout.paper(5).p_WA[1:], BsLayout.paper(5).p_WA[0]
    d = np.linalg.norm(pose.translation() - anchors, axis=1) - np.linalg.norm(pose.translation() - ref)
    cov = np.diag(np.full(4, 0.2 ** 2)) + 0.15 ** 2 * np.ones((4, 4))
    factor = tdoa_factor(X(0), d + np.array([0.1, -0.2, 0.05, 0.3]), anchors, ref, cov)
    assert np.allclose(factor.unwhitenedError(values), [-0.1, 0.2, -0.05, -0.3])
    analytic, _ = factor.linearize(values).jacobian()
    assert np.allclose(analytic[:, :3], 0.0)  # a rotation about the antenna does not move it
    numeric = _fd_whitened_jacobian(factor, values, (1e-6,))
    assert np.allclose(analytic, numeric, rtol=1e-6, atol=1e-6 * np.abs(analytic).max())


@pytest.mark.parametrize("options", [{}, {"lag_s": 2.0}])
def test_pseudoranges_recover_a_clock_1_ms_off_and_track_like_toa(options):
    msgs, initial, kin, _ = _stream("toa")
    toa = _ate(_online(make_estimator("graph", initial, imu=_IMU, **options), msgs), kin)
    msgs, initial, kin, maker = _stream("pseudorange")
    assert all(m.kind == "pseudorange" for m in msgs if isinstance(m, RangeMeasurement))
    graph = make_estimator("graph", initial, imu=_IMU, **options)
    pr = _ate(_online(graph, msgs), kin)
    t, offset, drift = graph.clock_estimates()
    err_m = (offset - clock_truth_at(maker.log, t)) * SPEED_OF_LIGHT
    # measured (no lag / 2 s lag): ATE toa 0.148 / 0.147 m, pseudorange 0.166 / 0.164 m; clock error 0.01 m at
    # the first fix, 0.03 m at the end, 0.13 m at worst after 5 s; drift −111.6 ppb (truth −111.6)
    assert len(t) == 100 and abs(err_m[-1]) < 1.0 and np.abs(err_m[t > 5.0]).max() < 1.0, err_m
    assert drift[-1] == pytest.approx(maker.log[-1][2], abs=5e-9)
    assert pr < 1.5 * toa, (pr, toa)
    assert np.array_equal(graph.estimate().p_WB, graph.estimate().p_WB)  # estimate() stays side-effect free


def test_tdoa_epochs_track_like_toa():
    msgs, initial, kin, _ = _stream("toa")
    toa = make_estimator("graph", initial, imu=_IMU)
    ate_toa = _ate(_online(toa, msgs), kin)
    msgs, initial, kin, _ = _stream("tdoa")
    rows = [m for m in msgs if isinstance(m, RangeMeasurement)]
    assert len(rows) == 400 and all(m.kind == "tdoa" and m.ref_id is not None for m in rows)  # 4 per epoch
    graph = make_estimator("graph", initial, imu=_IMU)
    ate = _ate(_online(graph, msgs), kin)
    # measured: ATE toa 0.148 m, tdoa 0.166 m (online); smoothed 0.081 and 0.119 m
    assert ate < 1.5 * ate_toa, (ate, ate_toa)
    assert len(graph.update_s) == len(toa.update_s) == 100  # one solve per epoch, as with ToA
    assert len(graph.clock_estimates()[0]) == 0  # no clock states


def test_toa_is_unchanged_and_rtt_is_the_same_factor():
    msgs, initial, _, _ = _stream("toa", seconds=8.0)
    rtt = [replace(m, kind="rtt") if isinstance(m, RangeMeasurement) else m for m in msgs]
    a = make_estimator("graph", initial, imu=_IMU)
    b = make_estimator("graph", initial, config=GraphConfig(imu=_IMU, clock=ClockModel(oscillator="ocxo")))
    c = make_estimator("graph", initial, imu=_IMU)
    on_a, on_b, on_c = _online(a, msgs), _online(b, msgs), _online(c, rtt)
    assert np.array_equal(on_a, on_b) and np.array_equal(on_a, on_c)  # bit for bit
    assert np.array_equal(a.smoothed_trajectory()[1], c.smoothed_trajectory()[1])
    assert np.array_equal(a.estimate().cov, c.estimate().cov)


def test_unsupported_kinds_and_settings_raise_clearly():
    from toa5g.radio import OptionError

    initial = InitialState(t=0.0, p_WB=np.zeros(3), q_WB=[1, 0, 0, 0])
    a, ref = np.array([5.0, 0.0, 3.0]), np.array([0.0, 5.0, 3.0])
    pr = RangeMeasurement(0.1, 0, a, 6.0, 0.2, kind="pseudorange")
    tdoa = RangeMeasurement(0.1, 0, a, 0.5, 0.2, kind="tdoa", ref_id=1, p_WA_ref=ref, sigma_ref=0.2)
    for options, z in (({"policy": "paper"}, pr), ({"estimate_bs": True}, tdoa)):
        with pytest.raises(UnsupportedMeasurement, match="policy='epochs' and estimate_bs=False"):
            make_estimator("graph", initial, **options).process(z)
    with pytest.raises(UnsupportedMeasurement, match="'doppler'"):
        make_estimator("graph", initial).process(replace(pr, kind="doppler"))
    graph = make_estimator("graph", initial)
    graph.process(pr)
    with pytest.raises(UnsupportedMeasurement, match="mixes pseudoranges"):
        graph.process(replace(pr, bs_id=1, kind="toa"))
    with pytest.raises(ValueError, match="no reference"):
        make_estimator("graph", initial).process(replace(tdoa, p_WA_ref=None))
    unusable = make_estimator("graph", initial)
    unusable.process(replace(tdoa, sigma_ref=float("nan")))
    assert unusable.n_rejected == 1
    with pytest.raises(OptionError, match="ClockModel"):
        GraphConfig(clock="tcxo")
    make_estimator("graph", initial, clock=ClockModel(oscillator="ocxo"))  # a registered option
