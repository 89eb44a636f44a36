"""IMU noise model: Allan deviation, vibration statistic, determinism, validation against real EuRoC."""

from __future__ import annotations

from dataclasses import replace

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
    noise_at_rest,
    sensor_options,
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


def test_noise_at_rest_measures_the_white_floor_where_the_rotors_are_off(sequences):
    """A synthetic pad phase (white noise 0.8× the prior, 3 s) then vibration: the densities come back within 5 %; on
    EuRoC only V1_03 has its rotors off on the pad (V1_01 and V2_02 idle them) and measures near its sensor.yaml."""
    rng = np.random.default_rng(1)
    n_rest, n = 600, 2000
    truth = 0.8 * np.array([ADIS16448.gyroscope_noise_density, ADIS16448.accelerometer_noise_density])
    w = rng.normal(0, truth[0] * np.sqrt(200), (n, 3))
    a = np.array([0, 0, 9.81]) + rng.normal(0, truth[1] * np.sqrt(200), (n, 3))
    w[n_rest:] += rng.normal(0, 0.05, (n - n_rest, 3))
    a[n_rest:] += rng.normal(0, 1.0, (n - n_rest, 3))
    found = noise_at_rest(ImuData(np.arange(n) / 200.0, w, a, ADIS16448), ADIS16448)
    assert found.gyroscope_noise_density == pytest.approx(truth[0], rel=0.05)
    assert found.accelerometer_noise_density == pytest.approx(truth[1], rel=0.05)
    assert found.accelerometer_random_walk == ADIS16448.accelerometer_random_walk  # not measurable in seconds
    assert noise_at_rest(ImuData(np.arange(n - n_rest) / 200.0, w[n_rest:], a[n_rest:]), ADIS16448) is None
    for name, (folder, gt) in sequences.items():
        seq = load_euroc(folder, gt)
        assert seq.imu.profile == seq.imu_profile  # the stream carries its sensor.yaml
        found = noise_at_rest(seq.imu, seq.imu_profile)
        if name == "V1_03_difficult":
            assert 0.8 < found.accelerometer_noise_density / seq.imu_profile.accelerometer_noise_density < 1.0
            assert 0.75 < found.gyroscope_noise_density / seq.imu_profile.gyroscope_noise_density < 1.0
        else:
            assert found is None, name


def test_sensor_options_follow_what_the_stream_declares():
    quiet = ImuNoiseModel(vibration=None).declared()
    vibrating = ImuNoiseModel().declared()
    assert quiet.vibration_free and not vibrating.vibration_free
    assert vibrating.profile == replace(ADIS16448, gyroscope_bias0_sigma=0.03, accelerometer_bias0_sigma=0.1)
    floor = {"sensor_accel_noise_density": 2.0e-3, "sensor_gyro_noise_density": 1.6968e-4}
    biases = {"sigma_bg0_radps": 0.03, "sigma_ba0_mps2": 0.1}  # the model's start-bias spreads, as bias priors
    assert sensor_options("eskf", None, quiet) == {"zupt": False, **floor, **biases}
    assert sensor_options("graph", {"zupt": True}, quiet) == {"zupt": True, **floor, **biases}  # the caller's stands
    assert sensor_options("eskf", {"sensor_accel_noise_density": 1e-3, "sigma_ba0_mps2": 0.3}, vibrating) == {
        "sensor_accel_noise_density": 1e-3, "sensor_gyro_noise_density": 1.6968e-4, "sigma_bg0_radps": 0.03,
        "sigma_ba0_mps2": 0.3}
    euroc = ImuData(np.zeros(0), np.zeros((0, 3)), np.zeros((0, 3)), ADIS16448)  # a sensor.yaml declares none
    assert sensor_options("eskf", None, euroc) == floor
    assert sensor_options("truth", None, quiet) == {}  # takes no options
    assert sensor_options("multilat", {}, quiet) == {}
    config = object()
    assert sensor_options("eskf", {"config": config}, quiet) == {"config": config}  # a whole config is left alone
