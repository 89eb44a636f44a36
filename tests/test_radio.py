"""Scenarios, layouts and the statistical range models."""

from __future__ import annotations

import numpy as np
import pytest

from toa5g.radio import (
    PAPER_BS_POSITIONS,
    SCENARIOS,
    BsLayout,
    RangeModel,
    UnknownNameError,
    epoch_times,
    get_scenario,
    simulate_ranges,
)


@pytest.mark.parametrize(("name", "fs", "step", "sigma"), [
    ("industrial", 122.88e6, 2.440, 0.704), ("3gpp", 245.76e6, 1.220, 0.352), ("mmmagic", 491.52e6, 0.610, 0.176)])
def test_numerology_matches_the_reference_table(name, fs, step, sigma):
    s = get_scenario(name)
    assert s.sample_rate_hz == fs
    assert s.sample_spacing_m == pytest.approx(step, abs=5e-4)
    assert s.quantization_sigma_m == pytest.approx(sigma, abs=5e-4)
    assert s.occupied_bandwidth_hz == pytest.approx(3300 * s.scs_hz)


def test_unknown_scenario_suggests_the_closest():
    with pytest.raises(UnknownNameError, match="Did you mean 'mmmagic'"):
        get_scenario("mmagic")


def test_paper_layout_subsets():
    assert np.array_equal(BsLayout.paper(3).p_WA, PAPER_BS_POSITIONS[:3])
    assert BsLayout.paper(5).names == ("BS1", "BS2", "BS3", "BS4", "BS5")
    for bad in (1, 6):
        with pytest.raises(ValueError, match=r"2\.\.5 BS"):
            BsLayout.paper(bad)
    with pytest.raises(ValueError, match=r"shape \(K, 3\)"):
        BsLayout(p_WA=np.zeros((3, 2)))
    with pytest.raises(ValueError, match="finite"):
        BsLayout(p_WA=[[0, 0, np.nan]])


def test_invalid_range_model_configs():
    with pytest.raises(UnknownNameError, match="gaussian"):
        RangeModel(kind="white")
    with pytest.raises(ValueError, match="rate_hz"):
        RangeModel(rate_hz=0)


def _walk(n: int = 4000) -> np.ndarray:
    rng = np.random.default_rng(7)
    return np.column_stack([rng.uniform(-3, 3, n), rng.uniform(-3, 3, n), rng.uniform(0.5, 2.5, n)])


@pytest.mark.parametrize("scenario", sorted(SCENARIOS))
@pytest.mark.parametrize("kind", ["gaussian", "quantized"])
def test_range_error_std_is_one_sample_quantization(scenario, kind):
    p = _walk()
    layout = BsLayout.paper(5)
    z = simulate_ranges(np.arange(len(p)) * 0.2, p, layout, scenario, RangeModel(kind=kind),
                        np.random.default_rng(1))
    d = np.linalg.norm(p[:, None] - layout.p_WA[None], axis=2).ravel()
    err = np.array([m.range for m in z]) - d
    sigma = SCENARIOS[scenario].quantization_sigma_m
    assert np.std(err) == pytest.approx(sigma, rel=0.05)
    assert abs(np.mean(err)) < 0.1 * sigma
    if kind == "quantized":  # bounded by half a sample (plus the thermal term)
        assert np.abs(err).max() <= SCENARIOS[scenario].sample_spacing_m / 2 + 6 * 0.005


def test_quantized_error_is_a_sawtooth_correlated_in_time():
    """At drone speed the quantized error ramps over many epochs; white noise would not."""
    t = np.arange(0, 60, 0.2)
    p = np.column_stack([0.5 * t / 60 * 60 * 0.02, np.zeros_like(t), np.ones_like(t)])  # 0.01 m per epoch
    layout = BsLayout.paper(2)
    def lag1(kind):
        z = simulate_ranges(t, p, layout, "mmmagic", RangeModel(kind=kind), np.random.default_rng(3))
        e = (np.array([m.range for m in z]) - np.linalg.norm(p[:, None] - layout.p_WA[None], axis=2).ravel())
        e = e.reshape(len(t), -1)[:, 0]
        return np.corrcoef(e[:-1], e[1:])[0, 1]
    assert lag1("quantized") > 0.8
    assert abs(lag1("gaussian")) < 0.2


def test_same_seed_same_bytes():
    p = _walk(100)
    runs = [simulate_ranges(np.arange(100.0), p, BsLayout.paper(4), "3gpp", RangeModel(), np.random.default_rng(5))
            for _ in range(2)]
    assert np.array([m.range for m in runs[0]]).tobytes() == np.array([m.range for m in runs[1]]).tobytes()


def test_epoch_times():
    t = epoch_times(1.0, 2.0, 5.0)
    assert t == pytest.approx([1.0, 1.2, 1.4, 1.6, 1.8, 2.0])
