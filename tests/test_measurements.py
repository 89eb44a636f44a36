"""Measurement kinds beyond the paper's known-clock ToA: clocks, pseudoranges, DL-TDoA, RTT, and the estimators
and outputs that handle them."""

from __future__ import annotations

import dataclasses
import math

import gymnasium as gym
import numpy as np
import pytest

import toa5g  # noqa: F401  (registers the envs)
from toa5g.env import ReplayConfig, clock_options, run_replay
from toa5g.estimators import InitialState, UnsupportedMeasurement, make_estimator
from toa5g.estimators._eskf import ClockStates, range_rows
from toa5g.radio import (
    MEASUREMENT_KINDS,
    SPEED_OF_LIGHT,
    BsLayout,
    ClockModel,
    ClockTruth,
    Deployment,
    DeploymentError,
    MeasurementMaker,
    RangeMeasurement,
    RangeModel,
    RangeSampler,
    get_deployment,
    get_scenario,
)
from toa5g.sweep import RunSpec, SweepGrid

C = SPEED_OF_LIGHT


def _epoch(t: float, p: np.ndarray, p_WA: np.ndarray, sigma: float = 0.1) -> list[RangeMeasurement]:
    return [RangeMeasurement(t, k, p_WA[k], float(np.linalg.norm(p - p_WA[k])), sigma) for k in range(len(p_WA))]


def test_the_clock_process_is_the_two_state_oscillator_model_and_reproducible():
    model = ClockModel()
    s_f, s_g = model.spectral_densities
    assert s_f == pytest.approx(1e-21) and s_g == pytest.approx(2 * math.pi ** 2 * 2e-20)
    F, Q = model.transition(0.5)
    assert F.tolist() == [[1.0, 0.5], [0.0, 1.0]]
    assert Q[0, 0] == pytest.approx(s_f * 0.5 + s_g * 0.5 ** 3 / 3) and Q[0, 1] == pytest.approx(s_g * 0.125)
    a = ClockTruth(ClockModel(bs_sync_t1_ns=50.0), 64, np.random.default_rng(3))
    b = ClockTruth(ClockModel(bs_sync_t1_ns=50.0), 64, np.random.default_rng(3))
    assert [a.at(t)[0] for t in (0.1, 0.2, 1.0)] == [b.at(t)[0] for t in (0.1, 0.2, 1.0)]
    assert np.all(np.abs(a.sync0_s) <= 50e-9) and np.std(a.sync0_s) > 10e-9  # truncated N(0, (T1/2)²)
    with pytest.raises(ValueError, match="time runs forward"):
        a.at(0.5)
    # the offset's spread over many runs after 10 s matches the model (drift start spread included)
    ends = np.array([ClockTruth(ClockModel(ue_offset0_ns=0.0, ue_drift0_sigma_ppb=0.0), 1,
                                np.random.default_rng(s)).at(10.0)[0] for s in range(400)])
    assert np.std(ends) == pytest.approx(math.sqrt(model.transition(10.0)[1][0, 0]), rel=0.15)


def test_measurement_kinds_are_built_from_the_toa_ranges_with_the_clock_terms():
    p_WA = get_deployment("paper").p_WA
    p = np.array([1.0, 2.0, 1.0])
    zs = _epoch(0.2, p, p_WA)
    toa = MeasurementMaker("toa", ClockModel(), [f"BS{k + 1}" for k in range(5)], p_WA, p, np.random.default_rng(0))
    assert toa(zs) is zs and toa.clock is None  # passed through, nothing drawn
    model = ClockModel(bs_sync_t1_ns=50.0, ue_offset0_ns=1e6)
    pr_maker = MeasurementMaker("pseudorange", model, [f"BS{k + 1}" for k in range(5)], p_WA, p,
                                np.random.default_rng(1))
    pr = pr_maker(zs)
    b, sync = pr_maker._clocks[0.2]
    assert abs(b - 1e-3) < 1e-6  # 1 ms off: 300 km in every range
    for z, q in zip(zs, pr, strict=True):
        assert q.kind == "pseudorange" and q.range == pytest.approx(z.range + C * (b - sync[z.bs_id]), abs=1e-6)
        assert q.range - z.range == pytest.approx(pr_maker.clock_term_m(q), abs=1e-6)
    td_maker = MeasurementMaker("tdoa", model, [f"BS{k + 1}" for k in range(5)], p_WA, p, np.random.default_rng(1))
    td = td_maker(zs)
    ref = int(np.argmin(np.linalg.norm(p_WA - p, axis=1)))  # the closest BS to the start by default
    assert len(td) == 4 and {z.ref_id for z in td} == {ref} and ref not in {z.bs_id for z in td}
    for q in td:  # the UE clock cancels; the sync errors' difference stays
        true = np.linalg.norm(p - p_WA[q.bs_id]) - np.linalg.norm(p - p_WA[ref])
        assert q.range == pytest.approx(true - C * (sync[q.bs_id] - sync[ref]), abs=1e-6)
        assert q.sigma_ref == 0.1 and np.array_equal(q.p_WA_ref, p_WA[ref])
    named = MeasurementMaker("tdoa", dataclasses.replace(model, tdoa_reference="BS3"), [f"BS{k + 1}" for k in range(5)],
                             p_WA, p, np.random.default_rng(1))
    assert named.reference == 2
    rtt = MeasurementMaker("rtt", ClockModel(), [f"BS{k + 1}" for k in range(5)], p_WA, p, np.random.default_rng(2))
    true = np.linalg.norm(p - p_WA, axis=1)
    first, second = rtt(zs, true), rtt(_epoch(0.4, p, p_WA), true)
    assert len(first) == 5 and second == []  # every 2nd epoch (rtt_every)
    assert all(q.kind == "rtt" and q.sigma == pytest.approx(0.1 / math.sqrt(2)) for q in first)


def test_a_deployment_carries_its_clocks_and_checks_them(tmp_path):
    paper = get_deployment("paper")
    site = dataclasses.replace(paper, clock=ClockModel(bs_sync_t1_ns=50.0, tdoa_reference="BS2"))
    assert site.content_hash != paper.content_hash and "clock" not in paper.to_dict()  # old hashes stay
    for suffix in ("toml", "json", "yaml"):
        assert Deployment.load(site.save(tmp_path / f"lab.{suffix}")).clock == site.clock
    data = paper.to_dict()
    for clock, message in (({"oscilator": "tcxo"}, "Did you mean 'oscillator'"),
                           ({"oscillator": "rubidium"}, "valid: ocxo, tcxo, tcxo-low"),
                           ({"tdoa_reference": "BS9"}, "one of the BS ids"),
                           ({"bs_sync_t1_ns": -5}, r"clock.bs_sync_t1_ns: expected a finite number >= 0 and "
                                                   r"<= 1e\+09 ns, got -5")):
        with pytest.raises(DeploymentError, match=message):
            Deployment.from_dict({**data, "clock": clock})


def test_range_rows_jacobians_match_finite_differences():
    rng = np.random.default_rng(4)
    p, p_WA, p_ref = rng.normal(size=3), rng.normal(size=(4, 3)) * 10, rng.normal(size=3) * 10
    for ref in (None, p_ref):
        J = range_rows(p, p_WA, ref)[1]
        numeric = np.column_stack([(range_rows(p + e, p_WA, ref)[0] - range_rows(p - e, p_WA, ref)[0]) / 2e-6
                                   for e in np.eye(3) * 1e-6])
        assert np.allclose(J, numeric, atol=1e-8)


def test_estimators_without_a_clock_model_refuse_pseudoranges_clearly():
    initial = InitialState(t=0.0, p_WB=np.zeros(3), q_WB=[1, 0, 0, 0])
    z = RangeMeasurement(0.1, 0, np.array([5.0, 0, 0]), 5.0, 0.1, kind="pseudorange")
    for name in ("ekf", "eskf-paper"):
        with pytest.raises(UnsupportedMeasurement, match="eskf, graph and multilat take"):
            make_estimator(name, initial).process(z)
    make_estimator("eskf", initial).process(z)  # buffered for the epoch's stacked update


@pytest.fixture(scope="module")
def kinds():
    """A 40 s figure-8 replay per measurement kind (sim IMU, the gaussian radio: no cells, so the kinds differ by
    their clock handling alone), the UE clock starting 1 ms off."""
    site = dataclasses.replace(get_deployment("paper"), clock=ClockModel(ue_offset0_ns=1e6))
    return {kind: run_replay(ReplayConfig(sequence="builtin:figure8", measurement=kind, duration_s=40.0,
                                          radio="gaussian", deployment=site)).summary for kind in MEASUREMENT_KINDS}


def test_every_measurement_kind_replays_near_its_bound(kinds):
    toa = kinds["toa"]
    for kind, s in kinds.items():
        assert s["measurement"] == kind
        assert s["ate_m"] < 1.3 * s["bound_filter_m"] and s["ate_smoothed_m"] < 1.3 * s["bound_smooth_m"], kind
        assert s["ate_m"] < 1.8 * toa["ate_m"], kind  # measured 1.5x for pseudorange and tdoa, 1.0x for rtt
        # the noise-free values are the right ones: errors of the radio's size (√2 of it for a difference)
        assert max(map(abs, s["range_error"]["mean_m"])) < 0.1 and s["range_error"]["rms_m"] < 2 * s["range_sigma_m"]
    assert kinds["pseudorange"]["bound_filter_m"] > toa["bound_filter_m"]  # the clock costs information
    assert toa["clock"] is None and toa["clock_offset_rmse_ns"] is None


def test_a_ue_clock_1_ms_off_converges_and_is_reported(kinds):
    s = kinds["pseudorange"]
    assert s["clock"]["ue_offset0_ns"] == pytest.approx(1e6, abs=1.0)
    assert s["clock_offset_rmse_ns"] < 1.0  # 0.3 m; measured 0.27 ns
    assert s["clock_drift_rmse_ppb"] is not None and s["clock_drift_rmse_ppb"] < 5.0
    assert len(s["clock"]["bs_sync_ns"]) == 5 and kinds["tdoa"]["clock"]["tdoa_reference"] is not None


def test_the_envs_take_a_measurement_kind_with_fixed_info_shapes():
    env = gym.make("ToA5GHover-v0", measurement="tdoa", episode_s=2.0)
    _, info = env.reset(seed=0)
    shapes = {k: np.shape(v) for k, v in info["ranges"].items()}
    total = 0
    for _ in range(40):
        _, _, terminated, _, info = env.step(np.zeros(4, np.float32))
        assert {k: np.shape(v) for k, v in info["ranges"].items()} == shapes
        total += int(np.sum(info["ranges"]["valid"]))
    assert total > 0 and not terminated
    assert env.unwrapped.last_ranges == [] or env.unwrapped.last_ranges[0].kind == "tdoa"
    with pytest.raises(ValueError, match="unknown measurement 'toda'"):
        gym.make("ToA5GHover-v0", measurement="toda")


def test_the_sweep_has_a_measurements_axis_and_keeps_the_toa_run_ids():
    spec = RunSpec(sequence="builtin:figure8", imu="sim")
    assert spec.run_id == RunSpec(sequence="builtin:figure8", imu="sim", measurement="toa").run_id
    assert RunSpec(sequence="builtin:figure8", imu="sim", measurement="tdoa").run_id != spec.run_id
    grid = SweepGrid(sequences=("builtin:figure8",), imu=("sim",), scenarios=("mmmagic",), bs=(5,),
                     estimators=("eskf",), measurements=("toa", "pseudorange", "tdoa"))
    runs = grid.runs()
    assert [r.measurement for r in runs] == ["toa", "pseudorange", "tdoa"]
    assert "tdoa" in runs[2].label and runs[2].replay_config().measurement == "tdoa"
    with pytest.raises(ValueError, match="unknown measurement"):
        dataclasses.replace(grid, measurements=("pseudo",)).runs()


def test_exported_measurement_kinds_load_back_with_their_reference(tmp_path):
    from toa5g.env._export import load_toa

    r = run_replay(ReplayConfig(sequence="builtin:figure8", measurement="tdoa", duration_s=4.0), export=tmp_path)
    back, _ = load_toa(tmp_path, 0)
    assert [(z.kind, z.bs_id, z.ref_id, z.range, z.sigma_ref) for z in back] == \
        [(z.kind, z.bs_id, z.ref_id, z.range, z.sigma_ref) for z in r.measurements]
    assert all(np.array_equal(z.p_WA_ref, y.p_WA_ref) for z, y in zip(back, r.measurements, strict=True))
    data = tmp_path / "mav0" / "toa0" / "data.csv"
    lines = data.read_text().splitlines()
    data.write_text("\n".join([lines[0], lines[1].rsplit(",", 2)[0] + ",-1,0.1", *lines[2:]]) + "\n")
    with pytest.raises(ValueError, match="a tdoa row needs ref_id"):
        load_toa(tmp_path, 0)


def test_a_pseudorange_recording_plots_the_clock_against_the_truth(tmp_path):
    from rerun.chunk import RrdReader

    path = tmp_path / "pr.rrd"
    s = run_replay(ReplayConfig(sequence="builtin:figure8", measurement="pseudorange", duration_s=6.0),
                   record_path=path).summary
    rows: dict[str, int] = {}
    for chunk in RrdReader(path).store().stream():
        rows[str(chunk.entity_path)] = rows.get(str(chunk.entity_path), 0) + chunk.num_rows
    epochs = round(6.0 * 5)  # one clock estimate per ToA epoch after the first (5 Hz)
    for entity in ("/plots/clock/eskf/offset_ns", "/plots/clock/truth/offset_ns", "/plots/clock/eskf/error_ns"):
        assert epochs - 1 <= rows[entity] <= epochs + 1, (entity, rows.get(entity))
    assert s["clock_offset_rmse_ns"] is not None


def test_the_compiled_stacked_update_matches_its_numpy_reference():
    from toa5g.estimators._eskf import stacked_update_reference
    from toa5g.estimators._kernels import stacked_update

    rng = np.random.default_rng(7)
    for n, cols, m in ((15, [12.0, 13.0, 14.0], 4), (17, [12.0, 13.0, 14.0, 15.0], 6), (17, [0.0, 16.0], 1)):
        L = rng.normal(size=(n, n))
        P = L @ L.T + n * np.eye(n)
        H, r = rng.normal(size=(m, len(cols))), rng.normal(size=m)
        R = np.diag(rng.uniform(0.1, 1.0, m)) + 0.05
        dx_ref, P_ref, nis_ref = stacked_update_reference(P, np.array(cols), H, R, r)
        got, dx = P.copy(), np.zeros(n)
        nis = stacked_update(got, dx, H, np.array(cols), R, r, -1.0)
        assert nis == pytest.approx(nis_ref, rel=1e-12)
        np.testing.assert_allclose(dx, dx_ref, rtol=1e-10, atol=1e-12)
        np.testing.assert_allclose(got, P_ref, rtol=1e-10, atol=1e-12)
        untouched, dx = P.copy(), np.zeros(n)  # gated: nothing changes, the NIS is still reported
        assert stacked_update(untouched, dx, H, np.array(cols), R, r, nis / m / 2) == pytest.approx(nis)
        assert np.array_equal(untouched, P) and not dx.any()
    bad = np.zeros((15, 15))  # S = 0: not positive definite
    assert math.isnan(stacked_update(bad, np.zeros(15), np.ones((1, 1)), np.array([12.0]), np.zeros((1, 1)),
                                     np.ones(1), -1.0))
    with pytest.raises(ValueError, match="not an index"):
        stacked_update(P, np.zeros(n), H, np.array([99.0] * len(cols)), R, r, -1.0)


@pytest.mark.parametrize("kind", ["pseudorange", "tdoa", "rtt"])
def test_the_signal_chain_makes_every_measurement_kind(kind):
    s = run_replay(ReplayConfig(sequence="builtin:figure8", radio="signal", detector="refined", measurement=kind,
                                duration_s=6.0)).summary
    assert s["measurement"] == kind and s["n_ranges"] > 0
    assert s["ate_m"] < 0.3 and s["range_error"]["rms_m"] < 0.5  # measured 0.06 m and 0.02-0.06 m (20 s)


def test_a_ue_clock_moves_the_quantized_radios_sample_grid():
    """The UE samples on its own clock: the clock term goes in before the grid, so a drifting clock moves the cell
    error of a vehicle at rest (with the clock known the error stands still), and each pseudorange stays within
    half a cell of d + c·(b_u − δ_i); the replay and the envs make them the same way."""
    site = get_deployment("paper")
    p = np.array([1.0, 2.0, 1.0])
    layout = BsLayout(p_WA=site.p_WA)
    step = get_scenario("mmmagic").sample_spacing_m
    errors = {}
    for kind in ("toa", "pseudorange"):
        sampler = RangeSampler(layout, "mmmagic", RangeModel(), np.random.default_rng(4))
        maker = MeasurementMaker(kind, site.clock, [b.id for b in site.bs], site.p_WA, p, np.random.default_rng(5))
        rows = []
        for t in np.arange(50) / 5.0:
            zs = maker(sampler.measure(float(t), p, None, maker.offsets_m(float(t))), clocked=True)
            rows.append([z.range - np.linalg.norm(p - z.p_WA) - (maker.clock_term_m(z) if kind != "toa" else 0.0)
                         for z in zs])
        errors[kind] = np.array(rows)
    assert np.all(np.abs(errors["pseudorange"]) < step / 2 + 0.05)  # inside the cell (thermal σ 5 mm)
    assert zs[0].kind == "pseudorange" and zs[0].quantization_m == pytest.approx(step)  # so the row keeps its cell
    assert np.all(np.std(errors["toa"], axis=0) < 0.02)  # a standing grid: the same cell error every epoch
    assert np.all(np.std(errors["pseudorange"], axis=0) > 0.15 * step)  # uniform over the cell: 0.29 of it
    # a known clock draws nothing and changes nothing: toa ranges are the radio's as they always were
    plain = RangeSampler(layout, "mmmagic", RangeModel(), np.random.default_rng(4))
    assert [z.range for z in plain.measure(0.0, p)] == pytest.approx(errors["toa"][0] + np.linalg.norm(p - site.p_WA,
                                                                                                         axis=1))


def test_clock_state_rows_match_finite_differences():
    """The stacked update's rows over [δp, c·b, c·ḃ, β…] (``ClockStates.rows``) are the derivatives of
    h = ‖p − p_WA,i‖ + c·b + β_i (pseudoranges) and ‖p − p_WA,i‖ − ‖p − p_ref‖ + β_i − β_ref (differences)."""
    rng = np.random.default_rng(7)
    p, p_WA = rng.normal(size=3), rng.normal(size=(4, 3)) * 10
    for clock, ref in ((ClockModel(), None), (None, 3)):
        block = ClockStates(clock, sync_sigma_m=7.0)
        block.add_biases([3, 1, 0, 2])
        block.x = rng.normal(size=len(block.x))
        ids = [0, 1, 2]

        def h(q: np.ndarray, x: np.ndarray, block=block, ref=ref, ids=ids) -> np.ndarray:
            d = np.linalg.norm(q - p_WA[ids], axis=1) + x[[block.bias[i] for i in ids]]
            if ref is None:
                return d + x[0]
            return d - np.linalg.norm(q - p_WA[ref]) - x[block.bias[ref]]

        J = range_rows(p, p_WA[ids], None if ref is None else p_WA[ref])[1]
        cols, H, h_block = block.rows(ids, None if ref is None else [ref] * 3, J)
        full = np.zeros((3, 15 + len(block.x)))
        full[:, cols.astype(int)] = H
        e = 1e-6
        numeric = np.column_stack(
            [(h(p + e * u, block.x) - h(p - e * u, block.x)) / (2 * e) for u in np.eye(3)]
            + [(h(p, block.x + e * u) - h(p, block.x - e * u)) / (2 * e) for u in np.eye(len(block.x))])
        assert np.allclose(full[:, 12:], numeric, atol=1e-7)
        assert np.allclose(h(p, block.x) - (range_rows(p, p_WA[ids], None if ref is None else p_WA[ref])[0]),
                           h_block)


@pytest.fixture(scope="module")
def unsynchronized():
    """40 s figure-8 replays (sim IMU, gaussian radio) with the gNBs 50 ns apart (TR 38.855's T1): the ESKF's
    default (bias states from the deployment's [clock]) and without them."""
    site = dataclasses.replace(get_deployment("paper"), clock=ClockModel(bs_sync_t1_ns=50.0))
    return {(kind, estimator, states): run_replay(
        ReplayConfig(sequence="builtin:figure8", measurement=kind, duration_s=40.0, radio="gaussian", deployment=site,
                     estimator=estimator), estimator_options=None if states else {"sync_sigma_ns": 0.0}).summary
        for kind in ("pseudorange", "tdoa") for estimator in ("eskf", "graph") for states in (True, False)}


@pytest.mark.parametrize("estimator", ["eskf", "graph"])
def test_gnb_sync_errors_are_estimated_by_default(unsynchronized, estimator):
    for kind in ("pseudorange", "tdoa"):
        s, blind = unsynchronized[(kind, estimator, True)], unsynchronized[(kind, estimator, False)]
        assert max(map(abs, s["clock"]["bs_sync_ns"])) > 10  # metres of bias per gNB
        # measured (pseudorange / tdoa): ESKF 0.32 / 0.37 m, graph 0.38 / 0.38 m, against bounds of 0.52 / 0.51 m;
        # without the bias states 73 m / 8.1 m and 44 m / 34 m (the NLOS tests refusing the worst rows)
        assert s["ate_m"] < s["bound_filter_m"] and s["ate_smoothed_m"] < s["bound_smooth_m"], kind
        assert blind["ate_m"] > 10 * s["ate_m"], kind
        assert 0.5 < s["nees_position_mean"] < 6.0, kind  # honest (measured 1.1-1.3 of 3: on the safe side)


def test_the_deployments_clock_sets_the_estimators_clock_options():
    clock = ClockModel(oscillator="ocxo", bs_sync_t1_ns=50.0, bs_sync_wander_ns=0.1)
    assert clock_options("eskf", None, clock) == {"clock_oscillator": "ocxo", "sync_sigma_ns": clock.bs_sync_sigma_ns,
                                                  "sync_wander_ns": 0.1}
    assert clock.bs_sync_sigma_ns == pytest.approx(0.880 * 25.0, abs=0.01)  # the truncated Gaussian's σ
    assert clock_options("graph", {"sync_sigma_ns": 1.0}, clock)["sync_sigma_ns"] == 1.0  # the caller's word stands
    assert clock_options("eskf", None, ClockModel()) == {}  # the defaults are the filters' own
    assert clock_options("multilat", None, clock) == {} and clock_options("truth", None, clock) == {}


def test_the_eskf_fuses_pseudoranges_by_their_cells():
    """A clocked quantized radio's pseudoranges keep their cells, and the default ESKF fuses them by the cells (on
    the joint state with the clock): better than as Gaussians, and below the Gaussian bound."""
    runs = {q: run_replay(ReplayConfig(sequence="builtin:figure8", measurement="pseudorange", duration_s=40.0),
                          estimator_options=None if q is None else {"quantization_aware": q}).summary
            for q in (None, False)}
    cells, gaussian = runs[None], runs[False]
    # measured: 0.209 / 0.063 m with the cells, 0.317 / 0.149 m as Gaussians; bound 0.332 / 0.154 m
    assert cells["ate_m"] < 0.8 * gaussian["ate_m"] and cells["ate_smoothed_m"] < 0.6 * gaussian["ate_smoothed_m"]
    assert cells["ate_m"] < 0.8 * cells["bound_filter_m"]
    assert 0.5 < cells["nees_position_mean"] < 6.0  # measured 1.8 of 3


@pytest.mark.parametrize("estimator", ["eskf", "graph"])
@pytest.mark.parametrize("kind", ["pseudorange", "tdoa"])
def test_the_nlos_test_refuses_blocked_pseudoranges_and_differences(kind, estimator):
    """On a site with blocked links (the factory aisle, 60 % of the links NLOS) each row is tested against the
    epoch's shortest one (the clock cancels), a TDoA group re-referenced when its reference is blocked; the
    refusals are counted per row. Without the test the graph stops with a clear error."""
    def run(options):
        return run_replay(ReplayConfig(sequence="builtin:factory-aisle", deployment="factory", duration_s=60.0,
                                       measurement=kind, estimator=estimator), estimator_options=options).summary

    on = run(None)
    # measured (ESKF / graph): pseudorange 8.1 / 9.1 m, refusing 90 / 83 % of the NLOS rows and 11 / 0 % of the
    # LOS ones; tdoa 10.0 / 10.0 m, 83 / 86 % and 0 / 0 % (toa: 3.7 m). Without the test: pseudorange 58 m / the
    # graph diverges, tdoa 805 / 76 m
    assert on["ate_m"] < 20.0 and on["rejected_nlos_fraction"] > 0.7 and on["rejected_los_fraction"] < 0.2
    if estimator == "graph" and kind == "pseudorange":
        with pytest.raises(FloatingPointError, match=r"graph diverged at t=.*try robust=huber"):
            run({"nlos_gate_sigma": None})
        return
    off = run({"nlos_gate_sigma": None})
    assert on["ate_m"] < 0.3 * off["ate_m"], (on["ate_m"], off["ate_m"])
    assert off["rejected_nlos_fraction"] == 0.0


def _static_eskf_run(kinds: tuple[str, str], sync_ns: float) -> np.ndarray:
    """A vehicle at rest, 1 s of one unsynchronized kind then 1 s of the other (a UE clock 30 m off): the position
    error at the end."""
    from toa5g.estimators import EskfConfig, ImuSample
    from toa5g.estimators._eskf import Eskf

    p_WA = np.array([[10.0, 0, 3], [0, 10, 3], [-10, 0, 3], [0, -10, 3], [7, 7, 0]])
    p0 = np.array([0.5, 0.2, 1.0])
    d = np.linalg.norm(p0 - p_WA, axis=1)
    est = Eskf(InitialState(t=0.0, p_WB=p0, q_WB=[1, 0, 0, 0]), EskfConfig(sync_sigma_ns=sync_ns))
    for k in range(1, 202):
        t = k * 0.01
        est.process(ImuSample(t=t, w_WB_B=np.zeros(3), aproper_WB_B=np.array([0, 0, 9.81])))
        if k % 10 == 0 and k <= 200:
            if kinds[k > 100] == "pseudorange":
                rows = [RangeMeasurement(t, b, p_WA[b], d[b] + 30.0, 0.3, kind="pseudorange") for b in range(5)]
            else:
                rows = [RangeMeasurement(t, b, p_WA[b], d[b] - d[0], 0.3, kind="tdoa", ref_id=0, p_WA_ref=p_WA[0],
                                         sigma_ref=0.3) for b in range(1, 5)]
            for z in rows:
                est.process(z)
    return est.estimate().p_WB - p0


def test_one_eskf_run_takes_pseudoranges_and_differences_in_either_order():
    """A difference leaves the UE clock out of its rows (it cancels) when a clock block exists; a block without the
    UE clock (differences first, with gNB biases) refuses pseudoranges clearly."""
    for kinds in (("pseudorange", "tdoa"), ("tdoa", "pseudorange")):
        assert np.linalg.norm(_static_eskf_run(kinds, 0.0)) < 0.05, kinds  # measured 0.000 m
    assert np.linalg.norm(_static_eskf_run(("pseudorange", "tdoa"), 20.0)) < 0.05
    with pytest.raises(UnsupportedMeasurement, match="after range differences with sync_sigma_ns > 0"):
        _static_eskf_run(("tdoa", "pseudorange"), 20.0)


def test_a_tdoa_group_is_never_differenced_against_a_refused_row():
    """A reference link still waiting to be cleared is refused; the group is re-referenced to a row the test keeps."""
    from toa5g.estimators._eskf import NlosScreen, screen_tdoa_group

    screen = NlosScreen(5.0)
    screen.refuses(0, 10.0)  # link 0 refused before: it waits for clear epochs
    p_WA = np.array([[10.0, 0, 3], [0, 10, 3], [-10, 0, 3], [0, -10, 3]])
    group = [RangeMeasurement(1.0, b, p_WA[b], 0.1 * b, 0.3, kind="tdoa", ref_id=0, p_WA_ref=p_WA[0], sigma_ref=0.3)
             for b in (1, 2, 3)]

    def refusals(ids, _p_WA, z, sigma):  # innovations = the rows' values (a perfect prediction)
        return screen.against_shortest(ids, z, np.diag(sigma ** 2))

    kept, refused = screen_tdoa_group(group, refusals)
    assert refused == [] and [z.bs_id for z in kept] == [2, 3] and all(z.ref_id == 1 for z in kept)
    assert [z.range for z in kept] == pytest.approx([0.1, 0.2])
