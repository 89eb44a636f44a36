"""IMU noise model: Allan deviation, vibration statistic, determinism, validation against real EuRoC."""

from __future__ import annotations

import numpy as np
import pytest

from toa5g.env import (
    ADIS16448,
    ImuData,
    ImuNoiseModel,
    QuadrotorPhysics,
    SplineMotion,
    VibrationModel,
    allan_deviation,
    fit_allan_noise,
    hf_std,
    load_euroc,
)


def _static(n: int, rate: float = 200.0) -> ImuData:
    return ImuData(np.arange(n) / rate, np.zeros((n, 3)), np.tile([0.0, 0.0, 9.81], (n, 1)))


def test_allan_deviation_recovers_the_profile_densities():
    rate, hours = 200.0, 3.0
    n = int(hours * 3600 * rate)
    noisy, _ = ImuNoiseModel(vibration=None).apply(_static(n, rate), np.random.default_rng(0))
    taus = np.logspace(-1.5, np.log10(n / rate / 10), 25)
    for x, density, walk in ((noisy.w_WB_B, ADIS16448.gyroscope_noise_density, ADIS16448.gyroscope_random_walk),
                             (noisy.aproper_WB_B, ADIS16448.accelerometer_noise_density,
                              ADIS16448.accelerometer_random_walk)):
        adev = allan_deviation(x, rate, taus)
        fits = np.array([fit_allan_noise(taus, adev[:, k], n, rate) for k in range(3)])
        n_fit, k_fit = fits.mean(axis=0)
        assert n_fit == pytest.approx(density, rel=0.10)
        assert k_fit == pytest.approx(walk, rel=0.10)


def test_vibration_hits_its_high_frequency_std():
    vib = VibrationModel()
    g, a = vib.sample(200_000, 200.0, np.random.default_rng(2))
    assert hf_std(g, 200.0) == pytest.approx(vib.gyro_hf_std, rel=0.02)
    assert hf_std(a, 200.0) == pytest.approx(vib.accel_hf_std, rel=0.02)
    with pytest.raises(ValueError, match="pole_radius"):
        VibrationModel(pole_radius=1.0)


def test_same_seed_same_bytes():
    model = ImuNoiseModel()
    a, _ = model.apply(_static(5000), np.random.default_rng(11))
    b, _ = model.apply(_static(5000), np.random.default_rng(11))
    c, _ = model.apply(_static(5000), np.random.default_rng(12))
    assert a.w_WB_B.tobytes() == b.w_WB_B.tobytes() and a.aproper_WB_B.tobytes() == b.aproper_WB_B.tobytes()
    assert a.w_WB_B.tobytes() != c.w_WB_B.tobytes()


@pytest.mark.parametrize("name", ["V1_03_difficult", "V2_02_medium"])
def test_synthetic_imu_matches_real_high_frequency_content(sequences, name):
    """With vibration, synthetic HF std is within a factor 1.5 of the real IMU on every axis."""
    folder, gt = sequences[name]
    seq = load_euroc(folder, gt)
    ideal = QuadrotorPhysics().ideal_imu(SplineMotion(seq.ground_truth).evaluate(seq.imu.t))
    synthetic, _ = ImuNoiseModel().apply(ideal, np.random.default_rng(0))
    for real_x, syn_x in ((seq.imu.w_WB_B, synthetic.w_WB_B), (seq.imu.aproper_WB_B, synthetic.aproper_WB_B)):
        ratio = hf_std(syn_x, 200.0) / hf_std(real_x, 200.0)
        assert np.all((ratio > 1 / 1.5) & (ratio < 1.5)), ratio
    # the noise-free synthetic IMU explains the real one up to bias and vibration
    residual = seq.imu.aproper_WB_B - ideal.aproper_WB_B
    assert np.all(np.abs(np.median(residual, axis=0)) < 0.3)  # biases are ≈ 0.2 m/s² or less
    assert np.all(np.std(residual, axis=0) < 2.5)  # rotor vibration, about 1 m/s²
