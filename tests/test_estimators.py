"""The estimator contract, the registry and the ESKF."""

from __future__ import annotations

import sys

import numpy as np
import pytest

from toa5g.env import QuadrotorPhysics, builtin_motion
from toa5g.estimators import (
    DeadReckoning,
    Eskf,
    EskfConfig,
    Estimator,
    GroundTruth,
    ImuSample,
    InitialState,
    estimator_names,
    make_estimator,
    register_estimator,
)
from toa5g.estimators._eskf import CELL_QUIET_S
from toa5g.radio import BsLayout, RangeMeasurement, RangeModel, UnknownNameError, simulate_ranges


def _scenario_stream(duration_s=30.0, seed=0, noise_free_imu=True):
    motion = builtin_motion("lissajous", duration_s)
    t = np.arange(0.0, duration_s, 0.005)
    kin = motion.evaluate(t)
    imu = QuadrotorPhysics().ideal_imu(kin)
    rng = np.random.default_rng(seed)
    if not noise_free_imu:
        imu = type(imu)(imu.t, imu.w_WB_B + rng.normal(0, 2.4e-3, (len(t), 3)),
                        imu.aproper_WB_B + rng.normal(0, 0.03, (len(t), 3)))
    t_toa = np.arange(0.0, duration_s, 0.2)
    ranges = simulate_ranges(t_toa, motion.evaluate(t_toa).p_WB, BsLayout.paper(5), "mmmagic",
                             RangeModel(kind="gaussian"), rng)
    msgs = [(s.t, 0, s) for s in imu.samples()] + [(z.t, 2, z) for z in ranges]
    msgs += [(float(a), 1, GroundTruth(float(a), p, q, v)) for a, p, q, v in zip(t, kin.p_WB, kin.q_WB, kin.v_WB,
                                                                                strict=True)]
    msgs.sort(key=lambda m: (m[0], m[1]))
    initial = InitialState(t=0.0, p_WB=kin.p_WB[0], q_WB=kin.q_WB[0], v_WB=kin.v_WB[0])
    return [m for _, _, m in msgs], initial, kin


def _run(est, msgs):
    out = []
    for m in msgs:
        est.process(m)
        if isinstance(m, ImuSample):
            out.append(est.estimate().p_WB)
    return np.array(out)


def test_registry_names_and_suggestions():
    assert {"eskf", "imu", "truth"} <= set(estimator_names())
    initial = InitialState(t=0.0, p_WB=np.zeros(3), q_WB=[1, 0, 0, 0])
    with pytest.raises(UnknownNameError, match="Did you mean 'eskf'"):
        make_estimator("eskff", initial)
    with pytest.raises(ValueError, match="already registered"):
        register_estimator("eskf", Eskf)
    for name in estimator_names():
        assert isinstance(make_estimator(name, initial), Estimator)


def test_bad_configs_and_priors_raise():
    with pytest.raises(ValueError, match="accel_noise_density"):
        EskfConfig(accel_noise_density=-1.0)
    with pytest.raises(ValueError, match="unit quaternion"):
        InitialState(t=0.0, p_WB=np.zeros(3), q_WB=[2, 0, 0, 0])
    with pytest.raises(ValueError, match="p_WB"):
        InitialState(t=0.0, p_WB=[0, np.nan, 0], q_WB=[1, 0, 0, 0])


@pytest.mark.parametrize("name", ["eskf", "eskf-paper", "imu", "truth", "graph", "multilat", "ekf"])
def test_out_of_order_data_raises(name):
    est = make_estimator(name, InitialState(t=0.0, p_WB=np.zeros(3), q_WB=[1, 0, 0, 0]))
    est.process(ImuSample(1.0, np.zeros(3), np.array([0, 0, 9.81])))
    with pytest.raises(ValueError, match="out-of-order"):
        est.process(RangeMeasurement(0.5, 0, np.zeros(3), 1.0, 0.1))


def test_noise_free_dead_reckoning_follows_the_motion():
    """Synthetic IMU and the ESKF's propagation agree with the motion they came from."""
    msgs, initial, kin = _scenario_stream(20.0)
    p = _run(DeadReckoning(initial), msgs)
    assert np.abs(p - kin.p_WB).max() < 0.02  # first-order hold over 5 ms steps, 20 s


def test_real_estimators_ignore_ground_truth():
    msgs, initial, _ = _scenario_stream(5.0)
    nan_msgs = [GroundTruth(m.t, m.p_WB * np.nan, m.q_WB * np.nan, m.v_WB * np.nan)
                if isinstance(m, GroundTruth) else m for m in msgs]
    for name in ("eskf", "eskf-paper", "imu", "graph", "multilat", "ekf"):
        a = _run(make_estimator(name, initial), msgs)
        b = _run(make_estimator(name, initial), nan_msgs)
        assert np.array_equal(a, b)


def test_eskf_tracks_and_is_consistent():
    msgs, initial, kin = _scenario_stream(30.0, noise_free_imu=False)
    est = Eskf(initial, EskfConfig(accel_noise_density=2e-3, gyro_noise_density=1.7e-4))
    errs, nees = [], []
    for m in msgs:
        est.process(m)
        if isinstance(m, ImuSample):
            s = est.estimate()
            errs.append(s.p_WB)
            if m.t > 5.0:
                i = len(errs) - 1
                e = s.p_WB - kin.p_WB[i]
                nees.append(e @ np.linalg.solve(s.cov[12:15, 12:15], e))
    e = np.array(errs) - kin.p_WB
    rmse = np.sqrt(np.mean(np.sum(e[1000:] ** 2, axis=1)))
    # σ_r = 0.176 m with all 5 BS above the flight volume (VDOP ≈ 2.5): ≈ 0.18 m is the filtering limit
    assert rmse < 0.25
    assert 1.5 < np.mean(nees) < 6.0  # 3 for a consistent filter (measured 3.1)
    assert len(est.nis) == 750 and 0.7 < np.mean(est.nis) < 1.3  # one per range; 1 when consistent


def test_truth_estimator_reports_truth():
    msgs, initial, kin = _scenario_stream(2.0)
    p = _run(make_estimator("truth", initial), msgs)
    assert np.allclose(p[1:], kin.p_WB[:-1], atol=1e-12)  # truth of a tick arrives after its IMU sample


def test_rts_smoother_beats_the_filter_and_sits_near_its_bound():
    from toa5g.estimators import position_bound

    msgs, initial, kin = _scenario_stream(30.0, noise_free_imu=False)
    config = EskfConfig(accel_noise_density=2e-3, gyro_noise_density=1.7e-4)
    est = Eskf(initial, config)
    online = _run(est, msgs)
    t_s, p_s, q_s = est.smoothed_trajectory()
    assert np.array_equal(t_s, kin.t) and p_s.shape == (len(kin.t), 3) and np.allclose(np.linalg.norm(q_s, axis=1), 1)
    after = kin.t > 5.0
    rms_f = np.sqrt(np.mean(np.sum((online - kin.p_WB)[after] ** 2, axis=1)))
    rms_s = np.sqrt(np.mean(np.sum((p_s - kin.p_WB)[after] ** 2, axis=1)))
    assert rms_s < 0.7 * rms_f
    ranges = [m for m in msgs if isinstance(m, RangeMeasurement)]
    f_B = np.einsum("nji,nj->ni", kin.R_WB, kin.a_WB - np.array([0, 0, -9.81]))
    bound = position_bound(kin.t, kin.p_WB, kin.q_WB, kin.w_WB_B, f_B, np.array([z.t for z in ranges]),
                           np.array([z.p_WA for z in ranges]), np.array([z.sigma for z in ranges]), config)
    assert bound.smooth_rms_m(5.0) < bound.filter_rms_m(5.0)
    assert 0.75 < rms_f / bound.filter_rms_m(5.0) < 1.3  # a correct filter sits on its bound
    assert 0.75 < rms_s / bound.smooth_rms_m(5.0) < 1.3


def test_eskf_paper_is_the_vector_update_of_the_same_model():
    msgs, initial, _ = _scenario_stream(20.0, noise_free_imu=False)
    a = _run(make_estimator("eskf", initial, joseph=False), msgs)
    b = _run(make_estimator("eskf-paper", initial), msgs)
    # the sequential update relinearizes after each range, the vector one does not: nearly the same answer
    assert np.sqrt(np.mean(np.sum((a - b) ** 2, axis=1))) < 0.01
    assert make_estimator("eskf-paper", initial).smoothed_trajectory is None


def test_bad_imu_raises_and_bad_ranges_are_counted():
    est = Eskf(InitialState(t=0.0, p_WB=np.zeros(3), q_WB=[1, 0, 0, 0]))
    with pytest.raises(ValueError, match="not finite"):
        est.process(ImuSample(0.1, np.array([0.0, np.nan, 0.0]), np.array([0, 0, 9.81])))
    est.process(ImuSample(0.1, np.zeros(3), np.array([0, 0, 9.81])))
    for bad in (RangeMeasurement(0.2, 0, np.array([5.0, 0, 0]), np.nan, 0.1),
                RangeMeasurement(0.2, 0, np.array([5.0, 0, 0]), 5.0, 0.0)):
        est.process(bad)
    assert est.n_rejected == 2 and est.n_updates == 0
    assert np.all(np.isfinite(est.estimate().p_WB))


def test_multilateration_fix_and_its_geometry_covariance():
    from toa5g.estimators import gauss_newton_fix

    layout = BsLayout.paper(5)
    p_true = np.array([0.5, -1.0, 1.2])
    d = np.linalg.norm(p_true - layout.p_WA, axis=1)
    p, cov = gauss_newton_fix(np.zeros(3), layout.p_WA, d, np.full(5, 0.17))
    assert np.allclose(p, p_true, atol=1e-6)
    rng = np.random.default_rng(3)
    fixes = np.array([gauss_newton_fix(p_true, layout.p_WA, d + rng.normal(0, 0.17, 5), np.full(5, 0.17))[0]
                      for _ in range(2000)])
    assert np.allclose(np.sqrt(np.diag(np.cov(fixes.T))), np.sqrt(np.diag(cov)), rtol=0.1)
    assert 2.0 < np.sqrt(np.trace(cov)) / 0.17 < 3.0  # PDOP ≈ 2.5 in the room
    assert np.sqrt(cov[2, 2]) > np.sqrt(cov[0, 0])  # every BS above the room: the vertical is the weak axis
    assert gauss_newton_fix(np.zeros(3), layout.p_WA[:3], d[:3], np.full(3, 0.17)) is None
    est = make_estimator("multilat", InitialState(t=0.0, p_WB=np.zeros(3), q_WB=[1, 0, 0, 0]))
    for k in range(5):
        est.process(RangeMeasurement(1.0, k, layout.p_WA[k], float(d[k]), 0.17))
    est.process(ImuSample(1.1, np.zeros(3), np.zeros(3)))
    assert np.allclose(est.estimate().p_WB, p_true, atol=1e-6)


def _with_outlier(msgs, error_m, after_s=10.0):
    """The stream with its first range after ``after_s`` off by ``error_m``."""
    first = next(i for i, m in enumerate(msgs) if isinstance(m, RangeMeasurement) and m.t > after_s)
    z = msgs[first]
    return [*msgs[:first], RangeMeasurement(z.t, z.bs_id, z.p_WA, z.range + error_m, z.sigma), *msgs[first + 1:]]


def _rms(p, kin, after=5.0):
    keep = kin.t > after
    return np.sqrt(np.mean(np.sum((p - kin.p_WB)[keep] ** 2, axis=1)))


def test_graph_matches_the_eskf_online_and_smoothed():
    msgs, initial, kin = _scenario_stream(30.0, noise_free_imu=False)
    config = EskfConfig(accel_noise_density=2e-3, gyro_noise_density=1.7e-4)
    eskf, graph = Eskf(initial, config), make_estimator("graph", initial, imu=config)
    on_e, on_g = _run(eskf, msgs), _run(graph, msgs)
    assert _rms(on_g, kin) == pytest.approx(_rms(on_e, kin), rel=0.15)
    sm_e, sm_g = eskf.smoothed_trajectory()[1], graph.smoothed_trajectory()[1]
    assert _rms(sm_g, kin) == pytest.approx(_rms(sm_e, kin), rel=0.15) and _rms(sm_g, kin) < 0.7 * _rms(on_g, kin)
    assert len(graph.update_s) == 150  # one solve per range epoch (5 Hz x 30 s)


def test_robust_ranges_learn_a_links_real_noise_and_bound_an_outliers_pull():
    """``robust_ranges``: ranges that declare 0.05 m but scatter by 0.3 m are fused with what each link shows (each
    a 2 s running average of it; their mean to within 25 %), which tracks better than trusting the declared σ; one
    range 1.2 m short (fused: shorter than predicted) moves the robust filter less; quantized ranges are
    untouched. By default it applies to the ranges that declare a detector's resolution floor, and only to them."""
    from toa5g.radio import ToaDiagnostics

    msgs, initial, kin = _scenario_stream(30.0, noise_free_imu=False)
    rng = np.random.default_rng(5)
    noisy = [RangeMeasurement(m.t, m.bs_id, m.p_WA, m.range + rng.normal(0, 0.3), 0.05)
             if isinstance(m, RangeMeasurement) else m for m in msgs]
    on, off = Eskf(initial, EskfConfig(robust_ranges=True)), Eskf(initial)
    p_on, p_off = _run(on, noisy), _run(off, noisy)
    sigma = next(m.sigma for m in msgs if isinstance(m, RangeMeasurement))
    real = np.hypot(0.3, sigma)  # the added 0.3 m and the radio's own
    learned = np.sqrt(np.array(list(on._noise.values())))
    assert len(learned) == 5 and np.all((0.5 * real < learned) & (learned < 1.5 * real)), learned
    assert abs(learned.mean() / real - 1.0) < 0.25, learned
    assert _rms(p_on, kin) < 0.8 * _rms(p_off, kin) and not off._noise
    floored = [RangeMeasurement(m.t, m.bs_id, m.p_WA, m.range, m.sigma, ToaDiagnostics(0, 1.0, 10.0, True))
               if isinstance(m, RangeMeasurement) else m for m in noisy]
    assert np.array_equal(_run(Eskf(initial), floored), p_on)  # the default, for resolution-floor ranges
    bad = _with_outlier(msgs, -1.2)  # 7 σ short: fused (the NLOS test refuses a short one beyond 15 σ)
    jumps = []
    for config in (EskfConfig(robust_ranges=True), EskfConfig()):
        clean, hit = _run(Eskf(initial, config), msgs), _run(Eskf(initial, config), bad)
        jumps.append(np.abs(hit - clean).max())
    assert jumps[0] < 0.5 * jumps[1], jumps
    cells = [RangeMeasurement(m.t, m.bs_id, m.p_WA, m.range, m.sigma, quantization_m=0.6)
             if isinstance(m, RangeMeasurement) else m for m in msgs]
    assert np.array_equal(_run(Eskf(initial, EskfConfig(robust_ranges=True)), cells), _run(Eskf(initial), cells))


def test_graph_wildfire_threshold_changes_the_read_out_cost_not_the_answer():
    """iSAM2's wildfire threshold only limits how far back each online read-out back-substitutes: the newest node is
    at the root either way, and the smoothed trajectory back-substitutes the whole tree. GTSAM's own 0.001 against
    the default 0.01 and against 0 (every clique, every time): the same online and smoothed tracks (to within what
    different relinearization moments leave)."""
    msgs, initial, kin = _scenario_stream(30.0, noise_free_imu=False)
    config = EskfConfig(accel_noise_density=2e-3, gyro_noise_density=1.7e-4)
    runs = {}
    from toa5g.estimators import GraphConfig

    for wildfire in (0.0, 0.001, GraphConfig().wildfire_threshold):
        graph = make_estimator("graph", initial, imu=config, wildfire_threshold=wildfire)
        runs[wildfire] = (_run(graph, msgs), graph.smoothed_trajectory()[1])
    (online0, smooth0), *others = runs.values()
    for online, smooth in others:  # a few mm at most, against tracks 0.1-0.2 m RMS off the truth
        assert np.abs(online - online0).max() < 0.01 and np.abs(smooth - smooth0).max() < 0.01
        assert _rms(online, kin) == pytest.approx(_rms(online0, kin), rel=0.02)
        assert _rms(smooth, kin) == pytest.approx(_rms(smooth0, kin), rel=0.02)
    assert GraphConfig().wildfire_threshold == 0.01
    with pytest.raises(ValueError, match="wildfire_threshold"):
        GraphConfig(wildfire_threshold=-1.0)


@pytest.mark.parametrize("options", [{"policy": "paper", "node_interval_s": 0.1}, {"lag_s": 2.0}])
def test_graph_policies_and_fixed_lag_track(options):
    msgs, initial, kin = _scenario_stream(30.0, noise_free_imu=False)
    config = EskfConfig(accel_noise_density=2e-3, gyro_noise_density=1.7e-4)
    graph = make_estimator("graph", initial, imu=config, **options)
    online = _run(graph, msgs)
    t_s, p_s, _ = graph.smoothed_trajectory()
    assert np.array_equal(t_s, kin.t)
    assert _rms(online, kin) < 0.3 and _rms(p_s, kin) < _rms(online, kin)


def test_graph_robust_noise_resists_an_outlier_range():
    msgs, initial, kin = _scenario_stream(20.0, noise_free_imu=False)
    bad = _with_outlier(msgs, 15.0)
    config = EskfConfig(accel_noise_density=2e-3, gyro_noise_density=1.7e-4, nlos_gate_sigma=None)  # kernel alone
    errs = {}
    for robust in (None, "huber", "cauchy", "dcs"):
        g = make_estimator("graph", initial, imu=config, robust=robust)
        _run(g, bad)
        errs[robust] = _rms(g.smoothed_trajectory()[1], kin)
    assert errs["huber"] < 0.5 * errs[None] and max(errs["cauchy"], errs["dcs"]) < 0.6 * errs[None], errs
    screened = make_estimator("graph", initial, imu=EskfConfig(accel_noise_density=2e-3, gyro_noise_density=1.7e-4))
    _run(screened, bad)  # the default NLOS test refuses the (too long) outlier before it reaches the graph
    assert screened.n_rejected >= 1 and _rms(screened.smoothed_trajectory()[1], kin) < 0.5 * errs[None]


def test_graph_estimates_an_uncertain_bs_position():
    msgs, initial, _ = _scenario_stream(60.0, noise_free_imu=False)  # 30 s: 0.58 -> 0.60 m, 60 s: -> 0.11 m
    true_bs1 = BsLayout.paper(5).p_WA[0]
    wrong = true_bs1 + np.array([0.4, -0.3, 0.3])
    moved = [RangeMeasurement(m.t, m.bs_id, wrong, m.range, m.sigma) if isinstance(m, RangeMeasurement)
             and m.bs_id == 0 else m for m in msgs]
    config = EskfConfig(accel_noise_density=2e-3, gyro_noise_density=1.7e-4)
    g = make_estimator("graph", initial, imu=config, estimate_bs=True, bs_prior_sigma_m=1.0)
    _run(g, moved)
    est = g.bs_positions()[tuple(wrong)]
    assert np.linalg.norm(est - true_bs1) < 0.4 * np.linalg.norm(wrong - true_bs1)


def test_graph_config_validation():
    from toa5g.estimators import GraphConfig

    for bad, match in (({"policy": "nearest"}, "policy"), ({"robust": "welsch"}, "robust"), ({"lag_s": 0.0}, "lag_s")):
        with pytest.raises(ValueError, match=match):
            GraphConfig(**bad)


def test_transition_matches_finite_differences_of_the_nominal_propagation():
    """Φ·δx against propagating a perturbed nominal state with the same held IMU sample."""
    from toa5g.estimators import quat_conj, quat_log, quat_mul, transition
    from toa5g.estimators._so3 import quat_mul_exp_single, quat_to_rot_single

    rng = np.random.default_rng(4)
    q = quat_mul_exp_single(np.array([1.0, 0, 0, 0]), rng.normal(0, 0.5, 3))
    v, b_g, b_a = rng.normal(0, 1, 3), rng.normal(0, 0.01, 3), rng.normal(0, 0.1, 3)
    w_m, a_m, dt = rng.normal(0, 0.5, 3), np.array([0.3, -0.2, 9.9]), 0.005

    def step(q, b_g, v, b_a, p):
        rot = quat_to_rot_single(q)
        acc = rot @ (a_m - b_a) + np.array([0, 0, -9.81])
        return quat_mul_exp_single(q, (w_m - b_g) * dt), b_g, v + acc * dt, b_a, p + v * dt + 0.5 * acc * dt * dt

    def minus(x, y):
        return np.concatenate([quat_log(quat_mul(quat_conj(y[0]), x[0])), *(a - b for a, b in zip(x[1:], y[1:],
                                                                                                  strict=True))])

    base = (q, b_g, v, b_a, np.zeros(3))
    phi = transition(quat_to_rot_single(q), w_m - b_g, a_m - b_a, dt)
    for i in range(15):
        dx = np.zeros(15)
        dx[i] = 1e-6
        pert = (quat_mul_exp_single(q, dx[0:3]), b_g + dx[3:6], v + dx[6:9], b_a + dx[9:12], dx[12:15])
        numeric = minus(step(*pert), step(*base)) / 1e-6
        # Φ keeps ½(FΔt)², the held-sample nominal step does not: they agree to O(Δt²·|a|) ≈ 1e-4; a wrong
        # sign or block would differ by O(Δt·|a|) ≈ 5e-2
        assert np.allclose(numeric, phi[:, i], atol=2.5e-4), i


def test_compiled_propagation_matches_the_numpy_reference():
    """The compiled ESKF steps (``toa5g.estimators._kernels``) against ``transition``, the held-sample nominal step,
    the range update and ``_boxplus`` written in NumPy."""
    from toa5g.estimators._eskf import G_W, _boxplus, transition
    from toa5g.estimators._kernels import (
        all_finite,
        eskf_inject,
        eskf_propagate,
        eskf_propagate_covariance,
        eskf_range_cell,
        eskf_range_fuse,
        eskf_range_geometry,
        eskf_range_update,
    )
    from toa5g.estimators._quantized import MIN_CELL_MASS, cell_posterior, implied_site
    from toa5g.estimators._so3 import quat_mul_exp_single, quat_to_rot_single

    rng = np.random.default_rng(11)
    for _ in range(20):
        q = quat_mul_exp_single(np.array([1.0, 0, 0, 0]), rng.normal(0, 1.0, 3))
        b_g, v, b_a, p = rng.normal(0, 0.02, 3), rng.normal(0, 1, 3), rng.normal(0, 0.2, 3), rng.normal(0, 3, 3)
        w_m, a_m, dt = rng.normal(0, 1.0, 3), rng.normal([0, 0, 9.81], 2.0), rng.uniform(1e-4, 0.05)
        root = rng.normal(size=(15, 15))
        cov, phi_acc, qc = root @ root.T, rng.normal(size=(15, 15)), rng.uniform(1e-8, 1e-2, 15)
        x, rot = np.concatenate([q, b_g, v, b_a, p]), quat_to_rot_single(q)
        cov_out, phi_out = cov.copy(), phi_acc.copy()
        eskf_propagate(x, rot, cov_out, phi_out, w_m, a_m, dt, qc, G_W[2])

        phi = transition(quat_to_rot_single(q), w_m - b_g, a_m - b_a, dt)
        acc = quat_to_rot_single(q) @ (a_m - b_a) + G_W
        q_ref = quat_mul_exp_single(q, (w_m - b_g) * dt)
        np.testing.assert_allclose(cov_out, phi @ cov @ phi.T + np.diag(qc * dt), rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(phi_out, phi @ phi_acc, rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(x, np.concatenate([q_ref, b_g, v + acc * dt, b_a, p + v * dt + 0.5 * acc * dt ** 2]),
                                   rtol=1e-14, atol=1e-14)
        np.testing.assert_allclose(rot, quat_to_rot_single(q_ref), rtol=1e-14, atol=1e-14)
        alone, alone_phi = cov.copy(), phi_acc.copy()  # the covariance part alone
        eskf_propagate_covariance(alone, alone_phi, quat_to_rot_single(q), w_m - b_g, a_m - b_a, dt, qc)
        np.testing.assert_array_equal(alone, cov_out)
        np.testing.assert_array_equal(alone_phi, phi_out)
        unchanged = cov.copy()
        eskf_propagate(x, rot, None, None, w_m, a_m, dt, qc, G_W[2])  # nominal only: nothing else is touched
        np.testing.assert_array_equal(cov, unchanged)
        # one range: the Joseph form (and the plain one) written out, and x ⊕ δx against the record version
        u = rng.normal(size=3)
        u /= np.linalg.norm(u)
        H, var = np.r_[np.zeros(12), u], rng.uniform(1e-3, 1.0)
        K = cov @ H / (H @ cov @ H + var)
        A = (np.eye(15) - np.outer(K, H)) @ cov
        for joseph, expected in ((True, A @ (np.eye(15) - np.outer(K, H)).T + var * np.outer(K, K)), (False, A)):
            out = cov.copy()
            eskf_range_update(out, K, u, var, joseph)
            np.testing.assert_allclose(out, 0.5 * (expected + expected.T), rtol=1e-10, atol=1e-12)
            np.testing.assert_array_equal(out, out.T)
        # the range update of ``Eskf._update_range`` in two calls: geometry, then gain, covariance and injection
        p_wa, p_lin, geo = rng.normal(0, 10, 3), p + rng.normal(0, 0.1, 3), np.empty(20)
        assert eskf_range_geometry(x, cov, p_lin, p_wa, geo) == (geo[0], geo[1])
        u = (p_lin - p_wa) / np.linalg.norm(p_lin - p_wa)
        H = np.r_[np.zeros(12), u]
        np.testing.assert_allclose(geo[0], np.linalg.norm(p_lin - p_wa) + u @ (x[13:16] - p_lin), rtol=1e-14)
        np.testing.assert_allclose(geo[1:], np.r_[H @ cov @ H, u, cov @ H], rtol=1e-12, atol=1e-12)
        r, var = rng.normal(0, 0.3), rng.uniform(1e-3, 1.0)
        for mode in (0, 1, 2):
            divisor = geo[1] + var if mode < 2 else geo[1]
            K = cov @ H / divisor
            A = (np.eye(15) - np.outer(K, H)) @ cov
            expected = {0: A @ (np.eye(15) - np.outer(K, H)).T + var * np.outer(K, K), 1: A,
                        2: cov - var * np.outer(K, cov @ H)}[mode]
            x_out, rot_out, cov_out = x.copy(), rot.copy(), cov.copy()
            eskf_range_fuse(x_out, rot_out, cov_out, geo, divisor, r, var, mode)
            np.testing.assert_allclose(cov_out, 0.5 * (expected + expected.T), rtol=1e-10, atol=1e-12)
            x_ref, rot_ref = x.copy(), rot.copy()
            eskf_inject(x_ref, rot_ref, K * r)
            np.testing.assert_allclose(x_out, x_ref, rtol=1e-12, atol=1e-14)
        # a quantized range by its cell: cell_posterior's moments through mode 2, and implied_site's site
        z, cell, blur = geo[0] + rng.normal(0, 0.5), rng.uniform(0.5, 3.0), rng.uniform(0.0, 0.3)
        moments = cell_posterior(geo[0], geo[1], z, cell, blur)
        x_out, rot_out, cov_out = x.copy(), rot.copy(), cov.copy()
        site = eskf_range_cell(x_out, rot_out, cov_out, geo, z, cell, blur, MIN_CELL_MASS)
        if moments is None:
            assert site is None
            np.testing.assert_array_equal(cov_out, cov)
            np.testing.assert_array_equal(x_out, x)
        else:
            mean, post_var = moments
            x_ref, rot_ref, cov_ref = x.copy(), rot.copy(), cov.copy()
            eskf_range_fuse(x_ref, rot_ref, cov_ref, geo, geo[1], mean - geo[0], 1.0 - post_var / geo[1], 2)
            np.testing.assert_allclose(cov_out, cov_ref, rtol=1e-12, atol=1e-14)
            np.testing.assert_allclose(x_out, x_ref, rtol=1e-12, atol=1e-14)
            np.testing.assert_allclose(site, implied_site(geo[0], geo[1], mean, post_var, z), rtol=1e-10)
        on_antenna = np.empty(20)
        eskf_range_geometry(x, cov, p_wa, p_wa, on_antenna)
        assert np.isnan(on_antenna[0])
        dx = rng.normal(0, 0.1, 15)
        record = _boxplus(np.concatenate([np.zeros(3), x[4:16], x[0:4]]), dx)
        eskf_inject(x, rot, dx)
        np.testing.assert_allclose(np.concatenate([x[0:4], x[4:16]]), np.concatenate([record[15:19], record[3:15]]),
                                   rtol=1e-14, atol=1e-14)
        np.testing.assert_allclose(rot, quat_to_rot_single(x[0:4]), rtol=1e-15, atol=1e-15)
    with pytest.raises(ValueError, match="mode must be 0, 1 or 2"):
        eskf_range_fuse(x, rot, cov, geo, 1.0, 0.0, 1.0, 3)
    assert eskf_range_cell(x, rot, cov, geo, geo[0] + 1e3, 0.5, 0.1, MIN_CELL_MASS) is None  # an implausible cell
    assert all_finite(np.zeros(3), np.full(2, 1e308)) and all_finite()
    assert not all_finite(np.zeros(3), np.array([0.0, np.inf])) and not all_finite(np.array([np.nan]))
    with pytest.raises(TypeError, match="float64"):
        all_finite(np.zeros(3, np.float32))
    with pytest.raises(TypeError, match="x: expected 16 float64 values"):
        eskf_propagate(np.zeros(15), rot, None, None, w_m, a_m, dt, qc, G_W[2])
    with pytest.raises(TypeError, match="P: expected a C-contiguous"):
        eskf_propagate(x, rot, np.zeros((15, 15)).T[:, ::2], None, w_m, a_m, dt, qc, G_W[2])


@pytest.mark.parametrize("name", ["eskf", "graph"])
def test_nees_is_in_its_chi2_band_over_a_seeded_monte_carlo(name):
    """10 runs with IMU noise matching the model: the run-averaged 6-dof NEES sits in its 95 % band."""
    from scipy.stats import chi2

    from toa5g.estimators import quat_conj, quat_exp, quat_log, quat_mul

    runs, nees = 10, []
    for seed in range(runs):
        msgs, truth0, kin = _scenario_stream(20.0, seed=seed, noise_free_imu=False)
        config = EskfConfig(gyro_noise_density=2.4e-3 * np.sqrt(0.005), accel_noise_density=0.03 * np.sqrt(0.005),
                            gyro_random_walk=1e-6, accel_random_walk=1e-5, sigma_bg0_radps=1e-3,
                            sigma_ba0_mps2=1e-2)
        rng = np.random.default_rng(100 + seed)  # the prior is a draw around the truth (true biases are 0)
        q0 = quat_mul(truth0.q_WB, quat_exp(rng.normal(0, config.sigma_theta0_rad, 3)))
        initial = InitialState(t=0.0, p_WB=truth0.p_WB + rng.normal(0, config.sigma_p0_m, 3), q_WB=q0,
                               v_WB=truth0.v_WB + rng.normal(0, config.sigma_v0_mps, 3),
                               b_g=rng.normal(0, config.sigma_bg0_radps, 3),
                               b_a=rng.normal(0, config.sigma_ba0_mps2, 3))
        est = Eskf(initial, config) if name == "eskf" else make_estimator("graph", initial, imu=config)
        per_t, i = [], 0
        for m in msgs:
            est.process(m)
            if isinstance(m, ImuSample):
                if i % 200 == 100:  # 1 Hz, between range epochs (a graph has a covariance after its first solve)
                    s = est.estimate()
                    e = np.r_[quat_log(quat_mul(quat_conj(s.q_WB), kin.q_WB[i])), kin.p_WB[i] - s.p_WB]
                    idx = np.r_[0:3, 12:15]
                    per_t.append(e @ np.linalg.solve(s.cov[np.ix_(idx, idx)], e))
                i += 1
        nees.append(per_t)
    avg = np.mean(nees, axis=0)
    lo, hi = chi2.ppf([0.025, 0.975], 6 * runs) / runs
    assert np.mean((avg > lo) & (avg < hi)) >= 0.8, (lo, hi, avg)


def test_duplicated_stamps_and_divergence_are_defined():
    est = Eskf(InitialState(t=0.0, p_WB=np.zeros(3), q_WB=[1, 0, 0, 0]))
    est.process(ImuSample(0.1, np.zeros(3), np.array([0, 0, 9.81])))
    est.process(ImuSample(0.1, np.zeros(3), np.array([0, 0, 9.81])))  # same stamp: the newer sample is held
    assert est.estimate().t == 0.1
    est.process(ImuSample(0.2, np.zeros(3), np.array([0, 0, 1e200])))
    with np.errstate(over="ignore", invalid="ignore"), pytest.raises(FloatingPointError, match="diverged"):
        est.process(ImuSample(0.3, np.zeros(3), np.array([0, 0, 9.81])))
        est.process(RangeMeasurement(0.3, 0, np.array([5.0, 0, 0]), 5.0, 0.1))


def test_direct_ekf_tracks_like_the_eskf():
    msgs, initial, kin = _scenario_stream(30.0, noise_free_imu=False)
    config = EskfConfig(accel_noise_density=2e-3, gyro_noise_density=1.7e-4)
    eskf, ekf = _run(Eskf(initial, config), msgs), _run(make_estimator("ekf", initial, config=config), msgs)
    assert _rms(ekf, kin) == pytest.approx(_rms(eskf, kin), rel=0.2)
    s = make_estimator("ekf", initial).estimate()
    assert s.cov.shape == (15, 15) and np.allclose(np.sqrt(s.cov[0, 0]), 0.05)  # the prior, in the ESKF's order


def test_direct_ekf_jacobian_matches_finite_differences():
    from toa5g.estimators._ekf import ekf_propagate

    rng = np.random.default_rng(5)
    q = rng.normal(size=4)
    x = np.concatenate([rng.normal(size=3), rng.normal(size=3), q / np.linalg.norm(q), rng.normal(0, 0.01, 3),
                        rng.normal(0, 0.1, 3)])
    w_m, a_m, dt = rng.normal(0, 0.5, 3), np.array([0.3, -0.2, 9.9]), 0.005
    _, jac = ekf_propagate(x, w_m, a_m, dt)
    for i in range(16):
        dx = np.zeros(16)
        dx[i] = 1e-7
        numeric = (ekf_propagate(x + dx, w_m, a_m, dt)[0] - ekf_propagate(x - dx, w_m, a_m, dt)[0]) / 2e-7
        assert np.allclose(numeric, jac[:, i], atol=1e-6), i


def test_sequential_updates_without_relinearization_equal_the_batch_update():
    from toa5g.estimators import EskfPaper

    msgs, initial, _ = _scenario_stream(3.0, noise_free_imu=False)
    cut = next(i for i, m in enumerate(msgs) if isinstance(m, RangeMeasurement) and m.t > 2.0)
    epoch = [m for m in msgs[cut:] if isinstance(m, RangeMeasurement) and m.t == msgs[cut].t]
    seq = Eskf(initial, EskfConfig(relinearize=False, joseph=False, gate_chi2=None))
    bat = EskfPaper(initial)
    for m in msgs[:cut]:  # IMU only before the epoch, so both filters reach it in the same state
        if isinstance(m, ImuSample):
            seq.process(m)
            bat.process(m)
    for z in epoch:
        seq.process(z)
        bat.process(z)
    bat.process(ImuSample(epoch[0].t + 1e-9, np.zeros(3), np.zeros(3)))  # a later message applies the batch
    seq.process(ImuSample(epoch[0].t + 1e-9, np.zeros(3), np.zeros(3)))
    a, b = seq.estimate(), bat.estimate()
    assert len(epoch) == 5 and np.abs(a.cov - b.cov).max() < 1e-10
    for field in ("p_WB", "v_WB", "b_g", "b_a"):
        assert np.abs(getattr(a, field) - getattr(b, field)).max() < 1e-10, field
    # attitude: successive corrections compose (q ⊗ Exp(a) ⊗ Exp(b)), the batch adds them (q ⊗ Exp(a + b)):
    # equal to second order in the corrections (6e-5 here)
    assert np.abs(a.q_WB - b.q_WB).max() < 5e-4


def test_one_bs_or_none_gives_finite_estimates_not_nan():
    msgs, initial, _ = _scenario_stream(10.0, noise_free_imu=False)
    one = [m for m in msgs if not isinstance(m, RangeMeasurement) or m.bs_id == 0]
    none = [m for m in msgs if not isinstance(m, RangeMeasurement)]
    for name in ("eskf", "graph", "ekf"):
        for stream in (one, none):
            p = _run(make_estimator(name, initial), stream)
            assert np.all(np.isfinite(p)), name
    lat = make_estimator("multilat", initial)
    _run(lat, one)
    assert lat.n_rejected == 50  # every single-BS epoch is refused and counted, the fix stays at the prior
    assert np.array_equal(lat.estimate().p_WB, initial.p_WB)


def test_fixed_lag_graph_publishes_a_delayed_estimate():
    msgs, initial, kin = _scenario_stream(10.0, noise_free_imu=False)
    g = make_estimator("graph", initial, lag_s=2.0)
    _run(g, msgs)
    newest, delayed = g.estimate(), g.delayed_estimate()
    assert newest.t - delayed.t == pytest.approx(2.0, abs=0.21)
    assert np.linalg.norm(delayed.p_WB - kin.p_WB[np.argmin(np.abs(kin.t - delayed.t))]) < 0.5


@pytest.mark.parametrize(("m", "P", "z", "cell", "sig"), [
    (10.0, 0.04, 10.1, 0.61, 0.005), (10.0, 0.01, 10.3, 0.61, 0.005), (5.0, 1.0, 5.2, 1.22, 0.05),
    (7.0, 0.0025, 6.9, 2.44, 0.2)])
def test_cell_posterior_moments_match_numerical_integration(m, P, z, cell, sig):
    from scipy.stats import norm

    from toa5g.estimators._quantized import cell_posterior

    r = np.linspace(m - 12 * np.sqrt(P), m + 12 * np.sqrt(P), 200_001)
    w = norm.pdf(r, m, np.sqrt(P)) * (norm.cdf((z + cell / 2 - r) / sig) - norm.cdf((z - cell / 2 - r) / sig))
    w /= w.sum()
    mean, var = cell_posterior(m, P, z, cell, sig)
    assert mean == pytest.approx(np.sum(w * r), abs=1e-6)
    assert var == pytest.approx(np.sum(w * (r - np.sum(w * r)) ** 2), rel=1e-4)


def _quantized_stream(seconds: float):
    """A Lissajous flight with a datasheet-noise IMU and the ``quantized`` mmMAGIC ranges of 5 BS."""
    motion = builtin_motion("lissajous", seconds)
    t = np.arange(0.0, seconds, 0.005)
    kin = motion.evaluate(t)
    imu = QuadrotorPhysics().ideal_imu(kin)
    rng = np.random.default_rng(1)
    noise_w, noise_a = rng.normal(0, 2.4e-3, (len(t), 3)), rng.normal(0, 0.03, (len(t), 3))
    imu = type(imu)(imu.t, imu.w_WB_B + noise_w, imu.aproper_WB_B + noise_a)
    t_toa = np.arange(0.0, seconds, 0.2)
    ranges = simulate_ranges(t_toa, motion.evaluate(t_toa).p_WB, BsLayout.paper(5), "mmmagic", RangeModel(), rng)
    assert ranges[0].quantization_m == pytest.approx(0.61, abs=0.001)
    msgs = [m for _, _, m in sorted([(s.t, 0, s) for s in imu.samples()] + [(z.t, 2, z) for z in ranges],
                                    key=lambda x: x[:2])]
    initial = InitialState(t=0.0, p_WB=kin.p_WB[0], q_WB=kin.q_WB[0], v_WB=kin.v_WB[0])
    return msgs, initial, kin


_DATASHEET = dict(accel_noise_density=2e-3, gyro_noise_density=1.7e-4)


@pytest.mark.parametrize(("name", "options"), [("eskf", {}), ("graph", {}), ("graph", {"lag_s": 2.0})])
def test_quantization_aware_update_beats_the_gaussian_one_on_quantized_ranges(name, options):
    msgs, initial, kin = _quantized_stream(40.0)
    out = {}
    for aware in (True, False):
        est = make_estimator(name, initial, quantization_aware=aware, **options, **_DATASHEET)
        out[aware] = _rms(_run(est, msgs), kin)
    assert out[True] < 0.8 * out[False], out
    if name == "graph":  # the online sites need the unary range factors
        with pytest.raises(ValueError, match="policy='epochs'"):
            make_estimator("graph", initial, quantization_aware=True, policy="paper")


def test_cells_are_used_by_default_only_after_an_epoch_that_fixed_the_position():
    """``quantization_aware=None`` (the default): the cell likelihood once the epoch before fused >= 4 ranges."""
    msgs, initial, _ = _quantized_stream(10.0)
    three = [m for m in msgs if not isinstance(m, RangeMeasurement) or m.bs_id < 3]
    n_epochs = sum(isinstance(m, RangeMeasurement) for m in msgs) // 5
    counts = {}
    for label, stream, aware in (("5 auto", msgs, None), ("3 auto", three, None), ("3 on", three, True),
                                 ("5 off", msgs, False)):
        est = Eskf(initial, EskfConfig(quantization_aware=aware, **_DATASHEET))
        _run(est, stream)
        counts[label] = est.n_cell_updates, est.n_updates
    assert counts["5 auto"][0] == counts["5 auto"][1] - 5 == 5 * (n_epochs - 1)  # all but the first epoch's
    assert counts["3 auto"][0] == counts["5 off"][0] == 0
    assert counts["3 on"][0] == counts["3 on"][1] == 3 * n_epochs
    assert EskfConfig().window_s == 2.0 and EskfConfig(smoother=False).window_s == 0.0
    # an NLOS refusal (a range 20 m too long at 4 s) turns the cells off for the next 10 s
    long_run, _, _ = _quantized_stream(20.0)
    est = Eskf(initial, EskfConfig(**_DATASHEET))
    bad = _with_outlier(long_run, 20.0, after_s=4.0)
    t_bad = next(m.t for m in bad if isinstance(m, RangeMeasurement) and m.t > 4.0)
    _run(est, bad)
    assert 1 <= est.n_rejected <= 10 and t_bad <= est._refused_t < t_bad + 3.0  # the link is held out a while
    t_epochs = np.unique([m.t for m in bad if isinstance(m, RangeMeasurement)])
    before = np.sum(t_epochs < t_bad) - 1  # all but the first epoch; then none until 10 s after the last refusal
    after = np.sum(t_epochs > est._refused_t + CELL_QUIET_S)
    assert after > 0
    expected = 5 * (before + after)  # a few ranges may fall back to the Gaussian (cell implausible under the prior)
    assert expected - 10 <= est.n_cell_updates <= expected, (est.n_cell_updates, before, after)


@pytest.mark.parametrize("name", ["ekf", "graph"])
def test_ekf_and_graph_use_cells_only_when_asked(name):
    """Without the ESKF's EP window the cells lose on coarse cells: None (the default) is off for these two."""
    msgs, initial, kin = _quantized_stream(6.0)
    three = [m for m in msgs if not isinstance(m, RangeMeasurement) or m.bs_id < 3]
    n_epochs = sum(isinstance(m, RangeMeasurement) for m in msgs) // 5
    counts, rms = {}, {}
    for label, stream, aware in (("5", msgs, None), ("5 on", msgs, True), ("3 on", three, True)):
        est = make_estimator(name, initial, quantization_aware=aware, **_DATASHEET)
        rms[label] = _rms(_run(est, stream), kin)
        counts[label] = est.n_cell_updates
    assert counts == {"5": 0, "5 on": 5 * n_epochs, "3 on": 3 * n_epochs}
    assert rms["5 on"] < rms["5"], rms  # mmMAGIC's narrow cells


def test_causal_ep_window_sharpens_the_online_estimate_on_quantized_ranges():
    msgs, initial, kin = _quantized_stream(40.0)

    def online(**options):
        return _run(Eskf(initial, EskfConfig(quantization_aware=True, **_DATASHEET, **options)), msgs)

    plain, window = online(ep_window_s=0.0), online(ep_window_s=2.0)
    assert np.array_equal(online(), window)  # the default window
    assert _rms(window, kin) < 0.97 * _rms(plain, kin), (_rms(window, kin), _rms(plain, kin))
    # causal: the track up to the middle of the stream is the same when the stream ends there
    half = len(msgs) // 2
    head = _run(Eskf(initial, EskfConfig(quantization_aware=True, ep_window_s=2.0, **_DATASHEET)), msgs[:half])
    assert np.array_equal(head, window[:len(head)])
    # no EP pass: the window re-solves the filter's own updates (their sites), up to the relinearization
    assert np.abs(online(ep_window_s=2.0, ep_window_passes=0) - plain).max() < 0.02
    with pytest.raises(ValueError, match="smoother=True"):
        EskfConfig(ep_window_s=2.0, smoother=False)


def test_compiled_ep_matches_the_numpy_reference(monkeypatch):
    """``ep_smooth`` (``estimators/_kernels.c``) against ``ep_smooth_reference`` on a recorded ESKF run: the whole
    run and a causal window, with a zero-velocity epoch and an epoch whose ranges were all gated."""
    eskf_module = sys.modules["toa5g.estimators._eskf"]
    ep_smooth = eskf_module.ep_smooth
    msgs, initial, _ = _quantized_stream(8.0)
    est = Eskf(initial, EskfConfig(quantization_aware=True, **_DATASHEET))
    _run(est, msgs)
    calls = []

    def record(records, lam, nu, *args):
        calls.append((tuple(np.array(r, copy=True) for r in records), lam.copy(), nu.copy(), args))
        return ep_smooth(records, lam, nu, *args)

    monkeypatch.setattr(eskf_module, "ep_smooth", record)
    est._ep_solve(0, 3, keep_sites=False)
    est._ep_solve(len(est._epochs) - 11, 2, keep_sites=False, newest_only=True)
    for records, lam, nu, args in calls:
        zupt = records[9].copy()
        zupt[3] = 1.0  # a zero-velocity epoch
        keep = records[8] != 5  # epoch 5 lost its ranges
        cut = [*records[:7], records[7][keep], records[8][keep], zupt, *(r[keep] for r in records[10:])]
        for inputs, site_lam, site_nu in ((records, lam, nu), (cut, lam[keep], nu[keep])):
            out = {}
            for kernel in (True, False):
                lam_k, nu_k = site_lam.copy(), site_nu.copy()
                smooth, cov = ep_smooth(tuple(np.array(r, copy=True) for r in inputs), lam_k, nu_k, *args,
                                        kernel=kernel)
                out[kernel] = smooth, cov, lam_k, nu_k
            for a, b in zip(out[True], out[False], strict=True):
                np.testing.assert_allclose(a, b, rtol=1e-9, atol=1e-10 * np.abs(b).max())
            assert not np.allclose(out[True][2], site_lam)  # the sites moved
    with pytest.raises(TypeError, match="p_lin: expected"):
        records = list(calls[0][0])
        records[6] = records[6][:-1]
        ep_smooth(tuple(records), calls[0][1].copy(), calls[0][2].copy(), *calls[0][3])


def test_expectation_propagation_sites_match_the_cell_posterior_in_one_undamped_pass():
    from toa5g.estimators import QuantizedSites
    from toa5g.estimators._quantized import cell_posterior

    m0, p0 = 10.0, 0.04  # a Gaussian prior on the range itself; one quantized range of it
    z = RangeMeasurement(0.0, 0, np.zeros(3), 10.3, float(np.hypot(0.61 / np.sqrt(12), 0.005)), quantization_m=0.61)
    sites = QuantizedSites([z], floor_m=0.005, damping=1.0)

    def marginal():
        lam = 1.0 / p0 + sites.lam[0]
        return (m0 / p0 + sites.nu[0]) / lam, 1.0 / lam

    sites.update(*map(np.atleast_1d, marginal()))
    mean, var = marginal()
    m_t, v_t = cell_posterior(m0, p0, 10.3, 0.61, 0.005)
    assert mean == pytest.approx(m_t, abs=1e-9) and var == pytest.approx(v_t, rel=1e-9)
    sites.update(*map(np.atleast_1d, marginal()))  # a fixed point: a second pass changes nothing
    assert marginal() == pytest.approx((m_t, v_t), rel=1e-9)


def test_expectation_propagation_smoothers_beat_the_rts_on_quantized_ranges():
    msgs, initial, kin = _quantized_stream(40.0)
    imu = EskfConfig(quantization_aware=False, **_DATASHEET)  # a Gaussian filter: the cells only offline
    runs = {"eskf": (Eskf(initial, imu), Eskf(initial, EskfConfig(ep_passes=0, quantization_aware=False,
                                                                  **_DATASHEET))),
            "graph": (make_estimator("graph", initial, imu=imu), make_estimator("graph", initial, imu=imu,
                                                                                 ep_passes=0))}
    err = {}
    for name, (ep, plain) in runs.items():
        on_ep, on_plain = _run(ep, msgs), _run(plain, msgs)
        assert np.array_equal(on_ep, on_plain)  # EP is offline: the online estimate is untouched
        err[name] = _rms(ep.smoothed_trajectory()[1], kin), _rms(plain.smoothed_trajectory()[1], kin)
        assert err[name][0] < 0.8 * err[name][1], err
    assert err["graph"][0] == pytest.approx(err["eskf"][0], rel=0.2), err


def test_optional_gate_rejects_and_counts_an_outlier():
    msgs, initial, kin = _scenario_stream(20.0, noise_free_imu=False)
    bad = _with_outlier(msgs, 15.0)
    config = dict(accel_noise_density=2e-3, gyro_noise_density=1.7e-4, nlos_gate_sigma=None)  # the χ² gate alone
    gated, plain = Eskf(initial, EskfConfig(gate_chi2=25.0, **config)), Eskf(initial, EskfConfig(**config))
    err_g, err_p = _rms(_run(gated, bad), kin), _rms(_run(plain, bad), kin)
    assert gated.n_rejected == 1 and plain.n_rejected == 0 and err_g < err_p


def test_covariance_blocks_keep_the_filter_and_its_smoother():
    msgs, initial, kin = _scenario_stream(30.0, noise_free_imu=False)
    exact, blocked = Eskf(initial, EskfConfig(**_DATASHEET)), Eskf(initial, EskfConfig(cov_block_s=0.04, **_DATASHEET))
    p_exact, p_blocked = _run(exact, msgs), _run(blocked, msgs)
    assert np.max(np.linalg.norm(p_exact - p_blocked, axis=1)) < 0.01
    # the covariance right after the last range epoch (both flushed there) agrees to a few per cent
    last = [e[4] for e in (exact._epochs[-1], blocked._epochs[-1])]
    assert np.allclose(np.sqrt(np.diag(last[1])), np.sqrt(np.diag(last[0])), rtol=0.05)
    s_exact, s_blocked = exact.smoothed_trajectory()[1], blocked.smoothed_trajectory()[1]
    assert _rms(s_blocked, kin) == pytest.approx(_rms(s_exact, kin), rel=0.05)
    with pytest.raises(ValueError, match="cov_block_s"):
        EskfConfig(cov_block_s=-0.1)


def _numeric_whitened_jacobian(factor, values, h=1e-6):
    """Central differences of a GTSAM factor's whitened error through each key's retraction."""
    import gtsam

    zero = values.zeroVectors()
    cols = []
    for key in factor.keys():
        for j in range(zero.at(key).size):
            out = []
            for sign in (1.0, -1.0):
                delta = gtsam.VectorValues(zero)
                step = np.zeros(zero.at(key).size)
                step[j] = sign * h
                delta.update(_one(key, step))
                out.append(factor.whitenedError(values.retract(delta)))
            cols.append((out[0] - out[1]) / (2.0 * h))
    return np.column_stack(cols)


def _one(key, vec):
    import gtsam

    v = gtsam.VectorValues()
    v.insert(key, vec)
    return v


def test_graph_factor_jacobians_match_finite_differences():
    import gtsam
    from gtsam.symbol_shorthand import B, C, L, V, X

    rng = np.random.default_rng(7)
    values = gtsam.Values()
    for i in range(2):
        values.insert(X(i), gtsam.Pose3(gtsam.Rot3.RzRyRx(*rng.normal(0, 0.3, 3)), rng.normal(0, 1, 3)))
        values.insert(V(i), rng.normal(0, 0.5, 3))
        values.insert(B(i), gtsam.imuBias.ConstantBias(rng.normal(0, 0.05, 3), rng.normal(0, 0.01, 3)))
    values.insert(C(0), 0.0)
    values.insert(L(0), np.array([3.0, -2.0, 3.5]))
    params = gtsam.PreintegrationCombinedParams.MakeSharedU(9.81)
    for setter in ("setGyroscopeCovariance", "setAccelerometerCovariance", "setBiasOmegaCovariance",
                   "setBiasAccCovariance", "setIntegrationCovariance"):
        getattr(params, setter)(1e-4 * np.eye(3))
    pim = gtsam.PreintegratedCombinedMeasurements(params, values.atConstantBias(B(0)))
    for _ in range(40):
        pim.integrateMeasurement(rng.normal([0, 0, 9.81], 0.5), rng.normal(0, 0.2, 3), 0.005)
    noise = gtsam.noiseModel.Isotropic.Sigma(1, 0.17)
    factors = {  # every factor the graph builds, at a random linearization point
        "PseudorangeFactorArm": gtsam.PseudorangeFactorArm(X(0), C(0), 4.0, np.array([3.0, -2.0, 3.5]), np.zeros(3),
                                                           0.0, noise),
        "RangeFactor3D": gtsam.RangeFactor3D(X(1), L(0), 4.0, noise),
        "CombinedImuFactor": gtsam.CombinedImuFactor(X(0), V(0), X(1), V(1), B(0), B(1), pim),
        "PriorFactorPose3": gtsam.PriorFactorPose3(X(0), gtsam.Pose3(), gtsam.noiseModel.Isotropic.Sigma(6, 0.2)),
        "PriorFactorConstantBias": gtsam.PriorFactorConstantBias(B(0), gtsam.imuBias.ConstantBias(),
                                                                 gtsam.noiseModel.Isotropic.Sigma(6, 0.1)),
    }
    for name, factor in factors.items():
        analytic, _ = factor.linearize(values).jacobian()
        numeric = _numeric_whitened_jacobian(factor, values)
        scale = max(1.0, np.abs(analytic).max())
        assert np.allclose(analytic, numeric, atol=1e-5 * scale), name


def test_linear_smoothing_of_the_expectation_propagation_reproduces_the_rts_without_passes():
    msgs, initial, kin = _quantized_stream(20.0)
    est = Eskf(initial, EskfConfig(ep_passes=0, quantization_aware=False, **_DATASHEET))  # Gaussian updates
    _run(est, msgs)
    # zero passes: the linear re-smoothing on the filter's own records is the RTS (both relative to x⁻); the
    # filter relinearizes range by range from the predicted state, the re-smoothing at the updated one, so
    # they differ where the corrections are largest (the first epochs: 6 cm; median 1 cm)
    _, to_pred_linear = est._expectation_propagation()
    _, to_pred_rts = est._rts()
    gap = np.linalg.norm(np.array(to_pred_linear)[:, 12:15] - np.array(to_pred_rts)[:, 12:15], axis=1)
    assert np.median(gap) < 0.015 and gap.max() < 0.08, gap
    t_epoch = np.array([e[0] for e in est._epochs])
    truth = kin.p_WB[np.searchsorted(kin.t, t_epoch - 1e-9)]
    p_pred = np.array([e[1][12:15] for e in est._epochs])
    rms = [np.sqrt(np.mean(np.sum((p_pred + np.array(c)[:, 12:15] - truth) ** 2, axis=1)))
           for c in (to_pred_linear, to_pred_rts)]
    assert rms[0] == pytest.approx(rms[1], rel=0.1), rms


def test_rest_detector_arms_on_vibration_then_needs_a_full_quiet_window():
    from toa5g.estimators import RestDetector

    rng = np.random.default_rng(0)
    det = RestDetector(0.5)  # thresholds from the ADIS16448 floor: 12 × √3 · N · √rate
    assert det.thresholds(200.0) == pytest.approx((12 * np.sqrt(600) * 2e-3, 12 * np.sqrt(600) * 1.7e-4))
    g = np.array([0.0, 0.0, 9.81])
    for k in range(140):  # 0.7 s of white noise at the floor (a vibration-free IMU): quiet, but never rest
        det.add(k * 0.005, rng.normal(0.08, 2e-4, 3), g + rng.normal(0, 3e-3 * np.sqrt(200), 3))
        assert not det.at_rest() and not det.armed
    for k in range(140, 280):  # rotors idling on the pad (5× the floor): armed, and at rest
        det.add(k * 0.005, rng.normal(0.08, 2e-3, 3), g + rng.normal(0, 0.15, 3))
        assert det.at_rest() == det.armed
    assert det.armed
    for k in range(280, 300):  # 0.1 s of rotor vibration in flight (1 m/s², 0.05 rad/s) is enough to leave rest
        det.add(k * 0.005, rng.normal(0.08, 0.05, 3), g + rng.normal(0, 1.0, 3))
    assert not det.at_rest()
    fresh = RestDetector(0.5)
    for k in range(140):  # idle rotors from the start: quiet once a full 0.5 s window is in
        fresh.add(k * 0.005, rng.normal(0.08, 2e-3, 3), g + rng.normal(0, 0.15, 3))
        assert fresh.at_rest() == (k * 0.005 >= 0.5)
    with pytest.raises(ValueError, match="window_s"):
        RestDetector(0.0, 0.6, 0.04)


def test_a_vibration_free_imu_gets_no_zero_velocity_updates_by_default():
    """A datasheet-noise IMU without vibration is as quiet in smooth flight as on the pad: the default rest test never
    arms on it (forced on with explicit thresholds it fires at the Lissajous' slow turning points)."""
    msgs, initial, kin = _scenario_stream(30.0, noise_free_imu=False)
    default = Eskf(initial, EskfConfig(**_DATASHEET))
    p_default = _run(default, msgs)
    assert default.n_zupt == 0 and not default._rest.armed
    forced = Eskf(initial, EskfConfig(**_DATASHEET, zupt=True))
    forced._rest.armed = True  # as if it had seen vibration
    p_forced = _run(forced, msgs)
    err = [np.sqrt(np.mean(np.sum((p - kin.p_WB) ** 2, axis=1))) for p in (p_default, p_forced)]
    assert forced.n_zupt > 0 and err[1] > 2 * err[0], (forced.n_zupt, err)


def test_rest_detector_flags_only_the_pad_phases_of_real_flights(sequences):
    """On the real EuRoC IMU, quiet windows are on the pad (rotors idle or off), never in flight."""
    from toa5g.env import load_euroc
    from toa5g.estimators import RestDetector

    for name, (folder, gt) in sequences.items():
        seq = load_euroc(folder, gt)
        imu, truth = seq.imu, seq.ground_truth
        det = RestDetector(0.5, accel_noise_density=seq.imu_profile.accelerometer_noise_density,
                           gyro_noise_density=seq.imu_profile.gyroscope_noise_density)
        flags = []
        for t, w, a in zip(imu.t, imu.w_WB_B, imu.aproper_WB_B, strict=True):
            det.add(t, w, a)
            flags.append(det.at_rest())
        flags = np.array(flags)
        inside = (imu.t >= truth.t[0] + 0.5) & (imu.t <= truth.t[-1])
        t = imu.t[inside & flags]
        # the truth's displacement over each flagged window
        moved = np.linalg.norm(np.array([np.interp(t, truth.t, truth.p_WB[:, i]) -
                                         np.interp(t - 0.5, truth.t, truth.p_WB[:, i]) for i in range(3)]).T, axis=1)
        assert moved.max() < 0.01, (name, moved.max())
        duration = imu.t[-1] - imu.t[0]
        assert flags[imu.t < imu.t[0] + 5].any() and flags[imu.t > imu.t[0] + duration - 5].any(), name
        assert flags.mean() < 0.1, name


def _static_stream(seconds: float = 10.0):
    """A vehicle sitting still on the pad with its rotors idling (accelerometer noise 5× the ADIS16448 floor: the rest
    test arms, and the IMU is quiet), quantized mmMAGIC ranges of 5 BS."""
    rng = np.random.default_rng(3)
    t = np.arange(0.0, seconds, 0.005)
    p = np.array([0.5, 1.0, 1.0])
    w = rng.normal(0, 2e-3, (len(t), 3))
    a = np.array([0.0, 0.0, 9.81]) + rng.normal(0, 0.15, (len(t), 3))
    t_toa = np.arange(0.0, seconds, 0.2)
    ranges = simulate_ranges(t_toa, np.tile(p, (len(t_toa), 1)), BsLayout.paper(5), "mmmagic", RangeModel(), rng)
    msgs = sorted([(s, 0, ImuSample(s, wi, ai)) for s, wi, ai in zip(t, w, a, strict=True)]
                  + [(z.t, 2, z) for z in ranges], key=lambda x: x[:2])
    # the prior believes the vehicle drifts at 0.14 m/s
    return [m for _, _, m in msgs], InitialState(t=0.0, p_WB=p, q_WB=[1, 0, 0, 0], v_WB=[0.1, -0.1, 0.0]), p


@pytest.mark.parametrize("name", ["eskf", "graph"])
def test_zero_velocity_updates_hold_a_vehicle_at_rest(name):
    msgs, initial, p_true = _static_stream()
    out = {}
    for zupt in (True, False):
        est = make_estimator(name, initial, zupt=zupt)
        for m in msgs:
            est.process(m)
        s = est.estimate()
        _, p_s, _ = est.smoothed_trajectory()
        out[zupt] = (np.linalg.norm(s.v_WB), np.sqrt(np.mean(np.sum((p_s - p_true) ** 2, axis=1))), est.n_zupt)
    assert out[True][2] >= 45 and out[False][2] == 0, out  # an update at each of the 50 epochs after the window
    assert out[True][0] < 0.01 and out[True][0] < 0.3 * out[False][0], out  # online velocity pinned at 0
    assert out[True][1] < out[False][1], out  # and the smoothed track stays closer to the pad


def test_the_nlos_gate_refuses_long_ranges_only_and_keeps_a_link_out_until_it_settles():
    """Ranges 15 m too long (a blocked link) are refused and leave the track as it was, and the link comes back after
    3 epochs within 1 σ; a range 1 m SHORT (5 σ: NLOS never shortens a range) is fused, 15 m short is refused."""
    import dataclasses

    msgs, initial, kin = _scenario_stream(20.0)

    def biased(sign: float, t_from: float, t_to: float) -> list:
        return [dataclasses.replace(m, range=m.range + sign * 15.0)
                if isinstance(m, RangeMeasurement) and m.bs_id == 2 and t_from <= m.t < t_to else m for m in msgs]

    clean = np.max(np.linalg.norm(_run(Eskf(initial), msgs) - kin.p_WB, axis=1))
    blocked = Eskf(initial)
    p_blocked = _run(blocked, biased(+1.0, 5.0, 10.0))
    assert 25 + 3 <= blocked.n_rejected <= 25 + 10  # the 25 blocked epochs, then 3 in a row within 1 σ to clear
    assert np.max(np.linalg.norm(p_blocked - kin.p_WB, axis=1)) < clean + 0.3  # 4 BS for 5 s, no jump
    open_gate = Eskf(initial, EskfConfig(nlos_gate_sigma=None))
    assert np.max(np.linalg.norm(_run(open_gate, biased(+1.0, 5.0, 10.0)) - kin.p_WB, axis=1)) > 1.0
    shorter = Eskf(initial)
    _run(shorter, [dataclasses.replace(m, range=m.range - 1.0) if isinstance(m, RangeMeasurement) and m.bs_id == 2
                   and 5.0 <= m.t < 6.0 else m for m in msgs])
    assert shorter.n_rejected == 0  # 5 σ shorter than predicted (not beyond 15 σ): fused
    gross = Eskf(initial)
    assert np.max(np.linalg.norm(_run(gross, biased(-1.0, 5.0, 10.0)) - kin.p_WB, axis=1)) < clean + 0.3
    assert gross.n_rejected == 25


def test_the_graph_screens_nlos_ranges_against_its_imu_prediction():
    """The same one-sided test in the graph (``epochs`` policy): 15 m too long on one link for 5 s is refused, and
    the track stays where the clean run's is; with the test off the graph follows the biased link."""
    import dataclasses

    msgs, initial, kin = _scenario_stream(20.0)
    biased = [dataclasses.replace(m, range=m.range + 15.0) if isinstance(m, RangeMeasurement) and m.bs_id == 2
              and 5.0 <= m.t < 10.0 else m for m in msgs]
    clean = np.max(np.linalg.norm(_run(make_estimator("graph", initial), msgs) - kin.p_WB, axis=1))
    graph = make_estimator("graph", initial)
    err = np.max(np.linalg.norm(_run(graph, biased) - kin.p_WB, axis=1))
    assert 25 <= graph.n_rejected <= 35 and err < clean + 0.3
    blind = make_estimator("graph", initial, nlos_gate_sigma=None)
    assert np.max(np.linalg.norm(_run(blind, biased) - kin.p_WB, axis=1)) > 1.0


def test_the_truth_baseline_reports_the_imu_biases_a_ground_truth_message_carries():
    est = make_estimator("truth", InitialState(t=0.0, p_WB=np.zeros(3), q_WB=[1, 0, 0, 0]))
    est.process(GroundTruth(0.1, np.ones(3), np.array([1.0, 0, 0, 0]), np.zeros(3)))
    assert np.array_equal(est.estimate().b_g, np.zeros(3))  # none known: the prior's
    est.process(GroundTruth(0.2, np.ones(3), np.array([1.0, 0, 0, 0]), np.zeros(3), [0.01, -0.02, 0.03], [0.1, 0, 0]))
    s = est.estimate()
    assert s.b_g.tolist() == [0.01, -0.02, 0.03] and s.b_a.tolist() == [0.1, 0, 0] and s.t == 0.2
