"""Signal-level ToA: receivers in AWGN against theory, the sidelobe trap, time vs frequency domain, the
stored QuaDRiGa channels, our channel generator, SNR modes and file errors."""

from __future__ import annotations

import warnings

import numpy as np
import pytest

from toa5g.radio import (
    CHANNEL_PARAMETERS,
    DETECTORS,
    PAPER_BS_POSITIONS,
    SPEED_OF_LIGHT,
    Blockage,
    ChannelFileError,
    ChannelModel,
    Detector,
    MultipathChannels,
    SidelobeWarning,
    SignalRadio,
    Snr,
    crlb_range_m,
    detect,
    get_detector,
    get_scenario,
    load_quadriga,
    prs_occasions,
    simulate_toa,
    time_domain_cir,
)

SCENARIOS = ("industrial", "3gpp", "mmmagic")


def _single_path(distances: np.ndarray, gain: complex = 1.0) -> MultipathChannels:
    n = len(distances)
    p_rx = np.c_[distances, np.zeros(n), np.zeros(n)]
    return MultipathChannels(np.arange(n) * 0.2, np.zeros((1, 3)), p_rx, (distances / SPEED_OF_LIGHT)[None, :, None],
                             np.full((1, n, 1), gain, dtype=complex), 5e9)


@pytest.fixture(scope="module")
def awgn() -> MultipathChannels:
    """400 single-path links at uniformly random fractional sample offsets."""
    return _single_path(np.random.default_rng(11).uniform(5.0, 45.0, 400))


@pytest.mark.parametrize("scenario", SCENARIOS)
def test_paper_detector_in_awgn_is_one_sample_quantization(scenario, awgn):
    err = simulate_toa(awgn, SignalRadio(scenario=scenario, detector="paper"), np.random.default_rng(1)).error_m
    q = get_scenario(scenario).quantization_sigma_m
    assert abs(err.std() / q - 1.0) < 0.10
    assert abs(err.mean()) < 0.2 * q


@pytest.mark.parametrize("scenario", SCENARIOS)
def test_refined_detector_in_awgn_reaches_the_crlb(scenario, awgn):
    radio = SignalRadio(scenario=scenario, detector="refined")
    err = simulate_toa(awgn, radio, np.random.default_rng(2)).error_m
    bound = crlb_range_m(radio.prs, radio.numerology, 10.0)
    assert err.std() < 1.5 * bound
    assert abs(err.mean()) < bound


def test_crlb_matches_the_reference_values():
    for scenario, mm in (("industrial", 6.5), ("3gpp", 3.3), ("mmmagic", 1.6)):
        radio = SignalRadio(scenario=scenario)
        assert crlb_range_m(radio.prs, radio.numerology, 10.0) * 1e3 == pytest.approx(mm, abs=0.1)


@pytest.mark.parametrize(("scenario", "bias"), [("industrial", -4.34), ("3gpp", -2.17), ("mmmagic", -1.08)])
def test_oversampled_amplitude_threshold_fires_on_the_sidelobe(scenario, bias, awgn):
    with pytest.warns(SidelobeWarning, match="sidelobe"):
        trap = Detector(name="trap", oversampling=8, metric="amplitude", threshold=0.2, interpolation="parabolic")
    assert trap.sidelobe_trap
    err = simulate_toa(awgn, SignalRadio(scenario=scenario, detector=trap), np.random.default_rng(3)).error_m
    assert np.median(err) == pytest.approx(bias, rel=0.1)


def test_no_named_detector_is_the_sidelobe_trap():
    assert not any(d.sidelobe_trap for d in DETECTORS.values())
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        Detector(oversampling=8, metric="power", threshold=0.2)  # power 0.2 = amplitude 0.447: safe
        Detector(oversampling=1, metric="amplitude", threshold=0.2)  # the sample grid never sees the sidelobe


def test_detector_validation_and_names():
    with pytest.raises(ValueError, match="metric"):
        Detector(metric="log")
    with pytest.raises(ValueError, match="threshold"):
        Detector(threshold=0.0)
    with pytest.raises(KeyError, match="Did you mean 'refined'"):
        get_detector("refine")


def test_diagnostics_and_snr_estimate_in_awgn(awgn):
    for snr_db in (0.0, 10.0):
        res = simulate_toa(awgn, SignalRadio(scenario="3gpp", detector="refined", snr=Snr(snr_db=snr_db)),
                           np.random.default_rng(4))
        assert np.all(res.first_to_max == 1.0)  # one path: the first peak is the strongest
        assert np.median(res.snr_db) == pytest.approx(snr_db, abs=1.0)
        z = res.measurements()[0]
        assert z.diagnostics.peak_index == res.peak_index[0, 0] and z.sigma == pytest.approx(0.05 * 1.2198, rel=1e-3)


@pytest.mark.parametrize("scenario", ["industrial", "mmmagic"])
def test_time_domain_and_frequency_domain_receivers_agree(scenario):
    rng = np.random.default_rng(5)
    for _ in range(3):
        d0 = rng.uniform(5.0, 40.0)
        tau = np.array([d0, d0 + rng.uniform(2.0, 8.0)]) / SPEED_OF_LIGHT
        g = np.array([1.0, 0.5 * np.exp(2j * np.pi * rng.uniform())])
        g /= np.linalg.norm(g)
        ch = MultipathChannels(np.zeros(1), np.zeros((1, 3)), np.array([[d0, 0.0, 0.0]]), tau[None, None],
                               g[None, None], 5e9)
        for name, tol in (("paper", 1e-9), ("refined", 0.01)):
            radio = SignalRadio(scenario=scenario, detector=name, snr=Snr(snr_db=30.0))  # noise apart by mm
            fd = simulate_toa(ch, radio, rng).range_m[0, 0]
            num = radio.numerology
            corr, n_re = time_domain_cir(tau, g, radio.prs, num, 0, 0, 30.0, radio.detector.oversampling, rng)
            td = detect(corr[None], num, radio.detector, num.cp_samples / num.sample_rate_hz, n_re).delay_s[0]
            assert td * SPEED_OF_LIGHT == pytest.approx(fd, abs=tol)


def test_link_budget_snr():
    radio = SignalRadio(scenario="mmmagic", snr=Snr(mode="link_budget", tx_power_dbm=0.0, noise_figure_db=7.0))
    pl = CHANNEL_PARAMETERS["mmmagic"].pathloss_db(np.array([10.0]), 78e9)
    snr = radio.snr.per_re_db(10 ** (-pl / 10), radio.prs, radio.numerology)
    expected = (0.0 - 10 * np.log10(3300)) - pl - (-174 + 10 * np.log10(120e3) + 7.0)
    assert snr == pytest.approx(expected)
    assert -13 < snr[0] < 4  # the reference's range for 28/78 GHz with a 0 dBm budget
    with pytest.raises(ValueError, match="SNR mode"):
        Snr(mode="measured")


def test_legal_periodicity_occasions_use_their_slots(awgn):
    t, slots = prs_occasions(0.0, 1.0, 120e3, 32)  # 2^3 · 4 slots at 120 kHz = 4 ms
    assert np.allclose(np.diff(t), 4e-3) and slots[:3].tolist() == [0, 32, 64] and slots[3] == 16
    ch = awgn.select(epochs=slice(0, len(t)))
    ch = MultipathChannels(t, ch.p_bs_W, ch.p_rx_W, ch.delays_s, ch.gains, ch.carrier_hz)
    res = simulate_toa(ch, SignalRadio(scenario="mmmagic", detector="refined"), np.random.default_rng(0), slots)
    assert np.abs(res.error_m).max() < 0.02
    with pytest.raises(ValueError, match="not legal"):
        prs_occasions(0.0, 1.0, 120e3, 200 * 8)


# --- stored QuaDRiGa channels (V1_01_easy, all 5 BS, SNR 10 dB per RE) --------------------------------------------

PAPER_BANDS = {"industrial": (0.6, 1.4), "3gpp": (0.30, 0.45), "mmmagic": (0.15, 0.20)}
REFINED_GAIN = {"industrial": 1.5, "3gpp": 5.0, "mmmagic": 5.0}


@pytest.mark.parametrize("scenario", SCENARIOS)
def test_quadriga_v101_paper_bands_and_refined_gain(scenario, quadriga_file):
    ch = load_quadriga(quadriga_file("V1_01_easy", scenario))
    assert ch.n_links == 5 and np.allclose(ch.p_bs_W, PAPER_BS_POSITIONS)
    paper = simulate_toa(ch, SignalRadio(scenario=scenario, detector="paper"), np.random.default_rng(0)).error_m
    refined = simulate_toa(ch, SignalRadio(scenario=scenario, detector="refined"), np.random.default_rng(0)).error_m
    lo, hi = PAPER_BANDS[scenario]
    std = paper.std(axis=1)
    assert np.all((std >= lo) & (std <= hi)), std
    rms = np.sqrt(np.mean(paper ** 2)) / np.sqrt(np.mean(refined ** 2))
    assert rms >= REFINED_GAIN[scenario], rms


def test_quadriga_reader_errors(tmp_path, quadriga_file):
    with pytest.raises(ChannelFileError, match="no such channel file"):
        load_quadriga(tmp_path / "missing.npz")
    src = dict(np.load(quadriga_file("V1_01_easy", "mmmagic")))
    bad = {k: v for k, v in src.items() if k != "gains"}
    np.savez(tmp_path / "nogains.npz", **bad)
    with pytest.raises(ChannelFileError, match="missing arrays"):
        load_quadriga(tmp_path / "nogains.npz")
    src["delays_s"] = src["delays_s"][:, :-1]
    np.savez(tmp_path / "shape.npz", **src)
    with pytest.raises(ChannelFileError, match="do not fit"):
        load_quadriga(tmp_path / "shape.npz")
    (tmp_path / "junk.npz").write_text("not a zip")
    with pytest.raises(ChannelFileError, match="not a readable"):
        load_quadriga(tmp_path / "junk.npz")
    track = dict(np.load(quadriga_file("V1_01_easy", "mmmagic")))
    track["p_rx_W"] = track["p_rx_W"].copy()
    track["p_rx_W"][7, 1] = np.nan  # slipped past the wrong-sequence check before
    np.savez(tmp_path / "nan_track.npz", **track)
    with pytest.raises(ChannelFileError, match="NaN/inf in p_rx_W"):
        load_quadriga(tmp_path / "nan_track.npz")


# --- our channel generator --------------------------------------------------------------------------------------


@pytest.mark.parametrize("scenario", SCENARIOS)
def test_generator_matches_the_scenario_tables(scenario):
    """Per-BS median DS and K over 200 draws within 15 % / 2 dB of the tables (industrial: per BS height)."""
    model = ChannelModel(scenario=scenario)
    rng = np.random.default_rng(6)
    p0 = np.array([[0.0, 0.0, 1.0]])
    draws = [model.generate(np.zeros(1), p0, PAPER_BS_POSITIONS, rng) for _ in range(200)]
    ds = np.median([c.delay_spread_s()[:, 0] for c in draws], axis=0)
    kf = np.median([c.k_factor_db()[:, 0] for c in draws], axis=0)
    for b, h in enumerate(PAPER_BS_POSITIONS[:, 2]):
        assert ds[b] == pytest.approx(model.params.delay_spread_median_s(model.carrier_hz, h), rel=0.15)
        assert kf[b] == pytest.approx(model.params.k_factor_median_db(model.carrier_hz, h), abs=2.0)


def test_generator_reference_medians():
    ind, gpp, mm = (CHANNEL_PARAMETERS[n] for n in SCENARIOS)
    assert gpp.delay_spread_median_s(28e9, 3.0) * 1e9 == pytest.approx(19.7, abs=0.1)
    assert mm.delay_spread_median_s(78e9, 3.0) * 1e9 == pytest.approx(10.1, abs=0.1)
    assert mm.k_factor_median_db(78e9, 3.0) == pytest.approx(14.4, abs=0.1)
    assert ind.k_factor_median_db(5e9, 2.0) == pytest.approx(0.4, abs=0.1)
    assert ind.k_factor_median_db(5e9, 6.0) == pytest.approx(-3.3, abs=0.1)
    assert 53e-9 < ind.delay_spread_median_s(5e9, 2.0) < ind.delay_spread_median_s(5e9, 6.0) < 93e-9


@pytest.fixture(scope="module")
def v101_track(quadriga_file) -> MultipathChannels:
    """The V1_01_easy receiver track at 5 Hz (the positions the stored channels were made for)."""
    return load_quadriga(quadriga_file("V1_01_easy", "mmmagic"))


def test_generator_is_spatially_consistent_and_deterministic(v101_track):
    t, p = v101_track.t, v101_track.p_rx_W
    ch = ChannelModel(scenario="3gpp").generate(t, p, PAPER_BS_POSITIONS, np.random.default_rng(7))
    assert np.allclose(ch.delays_s[:, :, 0] * SPEED_OF_LIGHT, ch.los_range_m, atol=1e-9)
    assert np.all(ch.delays_s[:, :, 1:] >= ch.delays_s[:, :, :1] - 1e-15)
    excess = (ch.delays_s - ch.delays_s[:, :, :1]) * SPEED_OF_LIGHT
    step = np.linalg.norm(np.diff(p, axis=0), axis=1)
    assert np.all(np.abs(np.diff(excess, axis=1)) <= 2.0 * step[None, :, None] + 1e-9)
    again = ChannelModel(scenario="3gpp").generate(t, p, PAPER_BS_POSITIONS, np.random.default_rng(7))
    assert again.gains.tobytes() == ch.gains.tobytes()


def test_generator_paper_detector_on_v101_falls_in_the_quadriga_bands(v101_track):
    rng = np.random.default_rng(0)
    for scenario in SCENARIOS:
        ch = ChannelModel(scenario=scenario).generate(v101_track.t, v101_track.p_rx_W, PAPER_BS_POSITIONS, rng)
        std = simulate_toa(ch, SignalRadio(scenario=scenario, detector="paper"), rng).error_m.std(axis=1)
        lo, hi = PAPER_BANDS[scenario]
        assert np.all((std >= lo) & (std <= hi)), (scenario, std)


def test_blockage_episodes(v101_track):
    block = Blockage(rate_per_s=0.2, mean_duration_s=2.0, attenuation_db=30.0)
    mask = block.sample(np.arange(0, 2000, 0.2), 5, np.random.default_rng(8))
    assert np.mean(mask) == pytest.approx(0.2 * 2.0 / (1 + 0.2 * 2.0), abs=0.05)
    clear = ChannelModel(scenario="mmmagic").generate(v101_track.t, v101_track.p_rx_W, PAPER_BS_POSITIONS,
                                                      np.random.default_rng(9))
    blocked = ChannelModel(scenario="mmmagic", blockage=block).generate(v101_track.t, v101_track.p_rx_W,
                                                                        PAPER_BS_POSITIONS, np.random.default_rng(9))
    ratio = np.abs(blocked.gains[:, :, 0]) / np.abs(clear.gains[:, :, 0])
    assert set(np.round(20 * np.log10(ratio)).ravel().tolist()) == {0.0, -30.0}
    with pytest.raises(ValueError, match="Blockage"):
        Blockage(mean_duration_s=0.0)


def test_robust_detector_recovers_a_missed_weak_los(v101_track, awgn):
    """Industrial links with K well below 0 dB: the power threshold misses the LOS; the tapered check finds it."""
    ch = ChannelModel(scenario="industrial").generate(v101_track.t, v101_track.p_rx_W, PAPER_BS_POSITIONS,
                                                      np.random.default_rng(0))
    rms = {name: np.sqrt(np.mean(simulate_toa(ch, SignalRadio(scenario="industrial", detector=name),
                                              np.random.default_rng(1)).error_m ** 2))
           for name in ("refined", "tapered", "robust")}
    assert rms["robust"] < 0.8 * min(rms["refined"], rms["tapered"]), rms
    same = [simulate_toa(awgn, SignalRadio(scenario="3gpp", detector=name), np.random.default_rng(2)).range_m
            for name in ("refined", "robust")]
    assert np.array_equal(*same)  # nothing to recover with one path
