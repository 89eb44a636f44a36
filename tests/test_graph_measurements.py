"""The graph's measurement kinds: pseudoranges with a clock chain, TDoA epochs, RTT as ToA (and what it refuses)."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from toa5g.env import QuadrotorPhysics, builtin_motion
from toa5g.estimators import EskfConfig, GraphConfig, ImuSample, InitialState, make_estimator
from toa5g.estimators._graph import clock_process_factor, tdoa_factors
from toa5g.estimators._registry import UnsupportedMeasurement
from toa5g.radio import SPEED_OF_LIGHT, BsLayout, RangeMeasurement, RangeModel, simulate_ranges
from toa5g.radio._clock import ClockModel, MeasurementMaker, clock_truth_at

_IMU = EskfConfig(accel_noise_density=2e-3, gyro_noise_density=1.7e-4)


_CLOCK_1MS = ClockModel(ue_offset0_ns=1e6)


def _stream(kind: str, seconds: float = 20.0, seed: int = 0, clock: ClockModel = _CLOCK_1MS):
    """A Lissajous flight with a noisy IMU and 5 Hz Gaussian mmMAGIC ranges of the paper's 5 BS, turned into
    ``kind`` epoch by epoch with ``clock`` (a UE clock starting 1 ms off): (messages, initial state, kinematics,
    maker)."""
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
    maker = MeasurementMaker(kind, clock, layout.names, layout.p_WA, kin.p_WB[0],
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


def _augmented(jac: np.ndarray, r: np.ndarray, cov: np.ndarray) -> np.ndarray:
    """[JᵀΣ⁻¹J, −JᵀΣ⁻¹r; ·, rᵀΣ⁻¹r]: the Gaussian of error r + J·δ, as GTSAM's ``augmentedInformation``."""
    m = np.linalg.solve(np.linalg.cholesky(cov), np.column_stack([jac, -r]))
    return m.T @ m


def _values(pairs):
    import gtsam

    values = gtsam.Values()
    for key, value in pairs:
        values.insert(key, float(value))
    return values


def test_clock_process_factor_is_the_exact_gaussian_anywhere():
    import gtsam
    from gtsam.symbol_shorthand import C, D

    F, Q = ClockModel().transition(0.2)
    keys = (C(0), D(0), C(1), D(1))
    x_i = np.array([1e-3, 8e-8])
    factor = clock_process_factor(keys, F, Q, x_i, F @ x_i)
    jac = np.hstack([-F, np.eye(2)])
    rng = np.random.default_rng(3)
    sigma = np.sqrt(np.r_[np.diag(Q), np.diag(Q)])
    for scale in (0.0, 1.0, 1e3):  # at the linearization point, near it, and 1e3 σ (0.3 µs, 10 m) away
        x = np.r_[x_i, F @ x_i] + scale * sigma * rng.normal(size=4)
        values = _values(zip(keys, x, strict=True))
        # the CustomFactor's error it replaces, with the full Q (that factor's Gaussian.Covariance(Q) came out
        # diagonal: GTSAM drops off-diagonals under 1e-9 absolute, here all of Q). Rounded at 1e-19 s on the 1 ms
        # offsets (3e-9 σ), so the error compares to 1e-6
        r = x[2:] - F @ x[:2]
        expected = _augmented(jac, r, Q)
        assert factor.error(values) == pytest.approx(0.5 * expected[-1, -1], rel=1e-6, abs=1e-9)
        linear = factor.linearize(values)
        idx = np.r_[[keys.index(k) for k in linear.keys()], 4]
        assert np.allclose(linear.augmentedInformation(), expected[np.ix_(idx, idx)], rtol=1e-9,
                           atol=1e-12 * np.abs(expected).max()), scale
    # the process noise drawn from Q whitens to a unit 2-D Gaussian: mean squared norm 2
    sq = [2.0 * factor.error(_values(zip(keys, (*x_i, *(F @ x_i + w)), strict=True)))
          for w in rng.multivariate_normal(np.zeros(2), Q, 2000)]
    assert np.mean(sq) == pytest.approx(2.0, rel=0.1)
    assert isinstance(factor, gtsam.LinearContainerFactor)  # C++: no Python callback at solve time


def test_tdoa_factors_eliminate_to_the_correlated_differences():
    import gtsam
    from gtsam.symbol_shorthand import E, X

    rng = np.random.default_rng(5)
    layout = BsLayout.paper(5)
    anchors, ref = layout.p_WA[1:], layout.p_WA[0]
    sig, sig_ref = np.array([0.1, 0.2, 0.3, 0.15]), 0.25
    cov = np.diag(sig ** 2) + sig_ref ** 2 * np.ones((4, 4))
    pose = gtsam.Pose3(gtsam.Rot3.RzRyRx(*rng.normal(0, 0.5, 3)), rng.normal(0, 2, 3))
    t = np.asarray(pose.translation())
    d, d_ref = np.linalg.norm(t - anchors, axis=1), float(np.linalg.norm(t - ref))
    z = d - d_ref + np.array([0.1, -0.2, 0.05, 0.3])
    zs = [RangeMeasurement(0.1, k + 1, a, float(v), float(s), kind="tdoa", ref_id=0, p_WA_ref=ref,
                           sigma_ref=sig_ref) for k, (a, v, s) in enumerate(zip(anchors, z, sig, strict=True))]
    graph = gtsam.NonlinearFactorGraph()
    for factor in tdoa_factors(X(0), E(0), zs):
        graph.add(factor)
    u = (t - anchors) / d[:, None] - (t - ref) / d_ref
    jac = np.hstack([np.zeros((4, 3)), u @ pose.rotation().matrix()])  # Pose3's [δθ, δt]: δp = R δt
    expected = _augmented(jac, d - d_ref - z, cov)  # the difference model with its full covariance
    for clock in (0.0, -d_ref / SPEED_OF_LIGHT, 3e-6):  # the clock's value does not matter: it enters linearly
        values = gtsam.Values()
        values.insert(X(0), pose)
        values.insert(E(0), clock)
        _, rest = graph.linearize(values).eliminatePartialSequential(gtsam.Ordering([E(0)]))
        assert rest.size() == 1 and list(rest.at(0).keys()) == [X(0)]
        info = rest.at(0).augmentedInformation()
        assert np.allclose(info, expected, rtol=1e-9, atol=1e-9 * np.abs(expected).max()), clock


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


@pytest.mark.parametrize("options", [{}, {"lag_s": 2.0}])
def test_tdoa_epochs_track_like_toa(options):
    import gtsam

    msgs, initial, kin, _ = _stream("toa")
    toa = make_estimator("graph", initial, imu=_IMU, **options)
    ate_toa = _ate(_online(toa, msgs), kin)
    msgs, initial, kin, _ = _stream("tdoa")
    rows = [m for m in msgs if isinstance(m, RangeMeasurement)]
    assert len(rows) == 400 and all(m.kind == "tdoa" and m.ref_id is not None for m in rows)  # 4 per epoch
    graph = make_estimator("graph", initial, imu=_IMU, **options)
    ate = _ate(_online(graph, msgs), kin)
    # measured (no lag / 2 s lag): ATE toa 0.148 / 0.147 m, tdoa 0.166 / 0.164 m (online); smoothed toa 0.081 /
    # 0.086 m, tdoa 0.119 / 0.134 m; within 1e-9 m of the former CustomFactor on the correlated vector
    assert ate < 1.5 * ate_toa, (ate, ate_toa)
    assert len(graph.update_s) == len(toa.update_s) == 100  # one solve per epoch, as with ToA
    assert len(graph.clock_estimates()[0]) == 0  # no clock states
    letters = [chr(gtsam.Symbol(k).chr()) for k in graph._solver.calculateEstimate().keys()]
    assert letters.count("e") == letters.count("x") == (11 if options else 100)  # E(k) leaves with its node


@pytest.mark.parametrize("options", [{}, {"lag_s": 2.0}])
def test_gnb_sync_biases_are_graph_variables(options):
    """gNBs 50 ns apart (TR 38.855's T1): with ``sync_sigma_ns`` each gNB's bias is a variable S(bs) in every row's
    clock, in and out of the fixed-lag window, and the graph tracks; without, the biases pull it metres off."""
    import gtsam

    clock = ClockModel(ue_offset0_ns=1e6, bs_sync_t1_ns=50.0)
    for kind in ("pseudorange", "tdoa"):
        msgs, initial, kin, maker = _stream(kind, clock=clock)
        assert np.abs(maker.clock.sync0_s).max() * SPEED_OF_LIGHT > 5.0  # metres of bias
        blind = _ate(_online(make_estimator("graph", initial, imu=_IMU, **options), msgs), kin)
        graph = make_estimator("graph", initial, imu=replace(_IMU, sync_sigma_ns=clock.bs_sync_sigma_ns), **options)
        ate = _ate(_online(graph, msgs), kin)
        # measured (no lag / 2 s lag): pseudorange 0.38 / 0.36 m, tdoa 0.40 / 0.39 m (toa with synchronized gNBs:
        # 0.15 m); without the bias variables 14.9 / 4.8 m and 10.7 / 4.8 m
        assert ate < 0.6 and blind > 8 * ate, (kind, ate, blind)
        letters = [chr(gtsam.Symbol(k).chr()) for k in graph._solver.calculateEstimate().keys()]
        assert letters.count("s") == 5, kind  # one per gNB, kept in the window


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
    unusable.process(replace(tdoa, t=0.2, sigma_ref=0.0))  # the reference's row needs a weight, as in the ESKF
    assert unusable.n_rejected == 2
    with pytest.raises(OptionError, match="ClockModel"):
        GraphConfig(clock="tcxo")
    make_estimator("graph", initial, clock=ClockModel(oscillator="ocxo"))  # a registered option
