"""IMU streams, noise profiles and the IMU error model (white noise, bias random walk, vibration).

Discrete noise from continuous densities (sensor.yaml convention): white σ_d = N·√rate, bias
random-walk step K·√Δt. Rotor vibration is a band-pass AR(2) process per axis whose *high-frequency
std* (signal minus a 55 ms moving average, the statistic in the EuRoC reference) equals the
configured value; defaults are the mean of that statistic over V1_01, V1_03 and V2_02.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace

import numpy as np
from scipy.ndimage import uniform_filter1d
from scipy.signal import lfilter

from toa5g.estimators import ImuSample
from toa5g.radio import ClockModel


@dataclass(frozen=True)
class ImuData:
    """An IMU stream as arrays: t (N,) [s], w_WB_B (N, 3) [rad/s], aproper_WB_B (N, 3) [m/s²].

    What the stream declares about its sensor, for the estimators' defaults (``sensor_options``): ``profile``, its
    noise densities (a dataset's sensor.yaml, or the simulated IMU's profile; None: unknown), and
    ``vibration_free``, True only for a simulated IMU without rotor vibration (quiet in smooth flight, so no rest
    test can work on it).
    """

    t: np.ndarray
    w_WB_B: np.ndarray
    aproper_WB_B: np.ndarray
    profile: ImuProfile | None = None
    vibration_free: bool = False

    def __post_init__(self) -> None:
        n = len(self.t)
        if np.shape(self.w_WB_B) != (n, 3) or np.shape(self.aproper_WB_B) != (n, 3):
            raise ValueError(f"ImuData: expected (N, 3) gyro and accel for N={n} stamps, got "
                             f"{np.shape(self.w_WB_B)} and {np.shape(self.aproper_WB_B)}")

    def __len__(self) -> int:
        return len(self.t)

    def select(self, mask: np.ndarray) -> ImuData:
        return ImuData(self.t[mask], self.w_WB_B[mask], self.aproper_WB_B[mask], self.profile, self.vibration_free)

    def samples(self) -> list[ImuSample]:
        return [ImuSample(float(t), w, a) for t, w, a in zip(self.t, self.w_WB_B, self.aproper_WB_B, strict=True)]


@dataclass(frozen=True, kw_only=True)
class ImuProfile:
    """Continuous-time IMU noise densities (the ASL sensor.yaml fields).

    Args:
        gyroscope_noise_density: [rad/s/√Hz]. gyroscope_random_walk: [rad/s²/√Hz].
        accelerometer_noise_density: [m/s²/√Hz]. accelerometer_random_walk: [m/s³/√Hz].
        rate_hz: sample rate [Hz]. name: label.
        gyroscope_bias0_sigma, accelerometer_bias0_sigma: the spread of the biases at the start [rad/s, m/s²] (a
            datasheet's turn-on bias; the envs' simulated IMU declares its own), or None: not declared. Not ASL keys:
            toa5g writes and reads them where it knows them.
    """

    gyroscope_noise_density: float
    gyroscope_random_walk: float
    accelerometer_noise_density: float
    accelerometer_random_walk: float
    rate_hz: float = 200.0
    name: str = "imu"
    gyroscope_bias0_sigma: float | None = None
    accelerometer_bias0_sigma: float | None = None

    def __post_init__(self) -> None:
        for key in ("gyroscope_noise_density", "gyroscope_random_walk", "accelerometer_noise_density",
                    "accelerometer_random_walk", "rate_hz", *BIAS0_KEYS):
            value = getattr(self, key)
            if value is None and key in BIAS0_KEYS:
                continue
            if not (np.isfinite(value) and value >= 0):
                raise ValueError(f"ImuProfile.{key} must be finite and >= 0, got {value!r}")
        if self.rate_hz <= 0:
            raise ValueError(f"ImuProfile.rate_hz must be > 0 Hz, got {self.rate_hz!r}")


BIAS0_KEYS = ("gyroscope_bias0_sigma", "accelerometer_bias0_sigma")
"""``ImuProfile``'s optional start-bias spreads (written to and read from sensor.yaml when declared)."""

ADIS16448 = ImuProfile(gyroscope_noise_density=1.6968e-4, gyroscope_random_walk=1.9393e-5,
                       accelerometer_noise_density=2.0e-3, accelerometer_random_walk=3.0e-3,
                       rate_hz=200.0, name="ADIS16448 (EuRoC sensor.yaml)")
"""The EuRoC VI-sensor IMU as its sensor.yaml gives it."""


def hf_std(x: np.ndarray, rate_hz: float, window_s: float = 0.055) -> np.ndarray:
    """Per-column std of x minus its centred moving average over ``window_s`` (high-frequency content)."""
    n = max(1, round(window_s * rate_hz))
    x = np.asarray(x, float)
    return np.std(x - uniform_filter1d(x, n, axis=0, mode="nearest"), axis=0)


@dataclass(frozen=True, kw_only=True)
class VibrationModel:
    """Rotor vibration as band-pass noise, per axis.

    Args:
        gyro_hf_std: (3,) target high-frequency std of the gyro [rad/s].
        accel_hf_std: (3,) target high-frequency std of the accelerometer [m/s²].
        center_hz: resonance of the AR(2) process [Hz] (rotor harmonics aliased into 0..rate/2).
        pole_radius: AR(2) pole radius in (0, 1); closer to 1 is more narrow-band.
    """

    gyro_hf_std: tuple[float, float, float] = (0.028, 0.060, 0.035)
    accel_hf_std: tuple[float, float, float] = (1.32, 0.59, 0.86)
    center_hz: float = 55.0
    pole_radius: float = 0.6

    def __post_init__(self) -> None:
        if not 0 < self.pole_radius < 1:
            raise ValueError(f"pole_radius must be in (0, 1), got {self.pole_radius!r}")
        for key in ("gyro_hf_std", "accel_hf_std"):
            v = np.asarray(getattr(self, key), float)
            if v.shape != (3,) or np.any(v < 0) or not np.all(np.isfinite(v)):
                raise ValueError(f"VibrationModel.{key} must be 3 finite values >= 0, got {getattr(self, key)!r}")

    def _ar(self, rate_hz: float) -> np.ndarray:
        theta = 2 * np.pi * self.center_hz / rate_hz
        return np.array([1.0, -2 * self.pole_radius * np.cos(theta), self.pole_radius**2])

    def unit_hf_std(self, rate_hz: float, window_s: float = 0.055) -> float:
        """HF std (as :func:`hf_std` measures it) of the AR process driven by unit white noise.

        Exact: the HF statistic is a linear filter, so its variance is the energy of the combined
        impulse response (AR response convolved with δ − moving average).
        """
        n = max(1, round(window_s * rate_hz))
        impulse = np.zeros(4096)
        impulse[0] = 1.0
        h = lfilter([1.0], self._ar(rate_hz), impulse)
        kernel = -np.full(n, 1.0 / n)
        kernel[n // 2] += 1.0
        return float(np.sqrt(np.sum(np.convolve(h, kernel) ** 2)))

    def sample(self, n: int, rate_hz: float, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
        """(gyro (n, 3), accel (n, 3)) vibration, drawn from ``rng``."""
        scale = np.concatenate([self.gyro_hf_std, self.accel_hf_std]) / self.unit_hf_std(rate_hz)
        x = lfilter([1.0], self._ar(rate_hz), rng.standard_normal((n, 6)), axis=0) * scale
        return x[:, :3], x[:, 3:]


@dataclass(frozen=True, kw_only=True)
class ImuNoiseModel:
    """What turns an ideal IMU into a realistic one.

    Args:
        profile: white-noise and bias random-walk densities.
        vibration: rotor vibration (None: off).
        gyro_bias0_sigma: 1-sigma of the initial gyro bias per axis [rad/s].
        accel_bias0_sigma: 1-sigma of the initial accelerometer bias per axis [m/s²].
    """

    profile: ImuProfile = ADIS16448
    vibration: VibrationModel | None = field(default_factory=VibrationModel)
    gyro_bias0_sigma: float = 0.03
    accel_bias0_sigma: float = 0.1

    def declared(self) -> ImuData:
        """An empty stream with what this model's streams declare: the profile with this model's start-bias spreads,
        vibration-free or not."""
        empty = np.zeros((0, 3))
        return ImuData(np.zeros(0), empty, empty, self.declared_profile(), self.vibration is None)

    def declared_profile(self) -> ImuProfile:
        """The profile with this model's start-bias spreads (``gyro_bias0_sigma``, ``accel_bias0_sigma``)."""
        return replace(self.profile, gyroscope_bias0_sigma=self.gyro_bias0_sigma,
                       accelerometer_bias0_sigma=self.accel_bias0_sigma)

    def apply(self, ideal: ImuData, rng: np.random.Generator) -> tuple[ImuData, np.ndarray]:
        """Noisy copy of ``ideal`` and the true biases (N, 6) [gyro, accel] at each sample."""
        n = len(ideal)
        p = self.profile
        dt = np.diff(ideal.t, prepend=ideal.t[0] - 1.0 / p.rate_hz)
        rate = 1.0 / np.median(dt)
        b0 = np.concatenate([rng.normal(0, self.gyro_bias0_sigma, 3), rng.normal(0, self.accel_bias0_sigma, 3)])
        walk = np.repeat([p.gyroscope_random_walk, p.accelerometer_random_walk], 3)
        steps = rng.standard_normal((n, 6)) * walk * np.sqrt(dt)[:, None]
        steps[0] = 0.0
        bias = b0 + np.cumsum(steps, axis=0)
        white = rng.standard_normal((n, 6)) * np.repeat(
            [p.gyroscope_noise_density, p.accelerometer_noise_density], 3) * np.sqrt(rate)
        w = ideal.w_WB_B + bias[:, :3] + white[:, :3]
        a = ideal.aproper_WB_B + bias[:, 3:] + white[:, 3:]
        if self.vibration is not None:
            vg, va = self.vibration.sample(n, rate, rng)
            w, a = w + vg, a + va
        return ImuData(ideal.t.copy(), w, a, p, self.vibration is None), bias


def allan_deviation(x: np.ndarray, rate_hz: float, taus: np.ndarray) -> np.ndarray:
    """Overlapping Allan deviation of rate samples x (N, k) at averaging times ``taus`` [s].

    Returns (len(taus), k). Uses the integrated signal θ: σ²(τ) = ⟨(θ_{i+2m} − 2θ_{i+m} + θ_i)²⟩ / (2τ²).
    """
    x = np.asarray(x, float)
    if x.ndim == 1:
        x = x[:, None]
    theta = np.concatenate([np.zeros((1, x.shape[1])), np.cumsum(x, axis=0)]) / rate_hz
    out = []
    for tau in taus:
        m = round(tau * rate_hz)
        if m < 1 or 2 * m >= len(theta):
            raise ValueError(f"tau={tau} s needs 1 <= m and 2m < N samples (m={m}, N={len(x)})")
        d = theta[2 * m:] - 2 * theta[m:-m] + theta[:-2 * m]
        out.append(np.sqrt(np.mean(d * d, axis=0) / (2 * (m / rate_hz) ** 2)))
    return np.array(out)


def fit_allan_noise(taus: np.ndarray, adev: np.ndarray, n_samples: int, rate_hz: float) -> tuple[float, float]:
    """White-noise density N and random walk K from an Allan deviation curve.

    Fits σ²(τ) = N²/τ + K²τ/3 by weighted least squares, each point weighted by its precision
    (≈ (n/m − 1) independent differences, variance ∝ σ⁴); the weights use the model, re-estimated a
    few times, because weighting by the noisy measured values biases K low.

    Returns:
        (N [unit/√Hz], K [unit/s/√Hz]) for a rate signal in [unit].
    """
    taus = np.asarray(taus, float)
    var = np.asarray(adev, float) ** 2
    A = np.column_stack([1.0 / taus, taus / 3.0])
    m = np.round(taus * rate_hz)
    model = var
    coef = np.zeros(2)
    for _ in range(5):
        w = np.sqrt(n_samples / m - 1.0) / model
        coef, *_ = np.linalg.lstsq(A * w[:, None], var * w, rcond=None)
        model = np.maximum(A @ coef, 1e-300)
    n_density, k_walk = np.sqrt(np.maximum(coef, 0.0))
    return float(n_density), float(k_walk)


REST_QUIET_FACTOR = 2.0
"""A window counts as rest for ``noise_at_rest`` when both spreads are within this factor of the prior's white floor."""


def noise_at_rest(imu: ImuData, prior: ImuProfile, window_s: float = 0.5) -> ImuProfile | None:
    """The prior with its white-noise densities measured on the stream's rest windows, or None when it shows none.

    The stream is cut into ``window_s`` windows; those whose accelerometer and gyro spreads (norm of the per-axis
    standard deviations) are both within ``REST_QUIET_FACTOR`` of what the prior's densities give at the stream's
    rate are rest with the rotors off (idling rotors vibrate several times above the floor, see ``RestDetector``).
    Their pooled per-axis variance gives the densities (σ_d = N·√rate); the random walks stay the prior's (seconds
    of rest cannot measure them). EuRoC V1_03 (2.5 s on the pad at its start): 1.90e-3 m/s²/√Hz and 1.44e-4
    rad/s/√Hz measured, against the sensor.yaml's 2.0e-3 and 1.70e-4; V1_01 and V2_02 idle their rotors on the pad
    and show no such window. These are the sensor's floor, which the rest test is calibrated on; they are not the
    filters' process noise, which must also cover the rotor vibration of flight (about 1 m/s², see
    ``EskfConfig``): even 0.03 m/s²/√Hz, 15× the floor, loses the 2-BS rows of V1_01.
    """
    if len(imu) < 3:
        return None
    rate = (len(imu) - 1) / float(imu.t[-1] - imu.t[0])
    n = max(3, round(window_s * rate))
    k = len(imu) // n
    if k == 0:
        return None
    cut = slice(0, k * n)
    var_w = imu.w_WB_B[cut].reshape(k, n, 3).var(axis=1)
    var_a = imu.aproper_WB_B[cut].reshape(k, n, 3).var(axis=1)
    floor = REST_QUIET_FACTOR ** 2 * 3.0 * rate
    rest = ((var_a.sum(axis=1) < floor * prior.accelerometer_noise_density ** 2)
            & (var_w.sum(axis=1) < floor * prior.gyroscope_noise_density ** 2))
    if not rest.any():
        return None
    return replace(prior, gyroscope_noise_density=float(np.sqrt(var_w[rest].mean() / rate)),
                   accelerometer_noise_density=float(np.sqrt(var_a[rest].mean() / rate)),
                   name=f"{prior.name}, white noise measured at rest ({rest.sum() * n / rate:.1f} s)")


def sensor_options(estimator: str, options: dict | None, imu: ImuData, profile: ImuProfile | None = None) -> dict:
    """``options`` for the registered ``estimator`` plus what the IMU stream declares, where it takes them and the
    caller did not set them: ``zupt=False`` for a vibration-free simulated IMU, the sensor's white-noise densities
    (``profile``, else the stream's own) as the rest test's floor, and its start-bias spreads, where declared, as the
    bias priors. A whole ``config``/``imu`` object is left alone."""
    from toa5g.estimators import estimator_options

    out = dict(options or {})
    specs = estimator_options(estimator)
    if specs is None or "config" in out or "imu" in out:
        return out
    if imu.vibration_free and "zupt" in specs:
        out.setdefault("zupt", False)
    profile = profile or imu.profile
    if profile is not None:
        for key, value in (("sensor_accel_noise_density", profile.accelerometer_noise_density),
                           ("sensor_gyro_noise_density", profile.gyroscope_noise_density),
                           ("sigma_bg0_radps", profile.gyroscope_bias0_sigma),
                           ("sigma_ba0_mps2", profile.accelerometer_bias0_sigma)):
            if key in specs and value is not None and value > 0:
                out.setdefault(key, value)
    return out


def clock_options(estimator: str, options: dict | None, clock: ClockModel) -> dict:
    """``options`` for the registered ``estimator`` plus what the deployment's ``[clock]`` declares, where it takes
    them and the caller did not set them: the UE oscillator class and its drift's spread (a datasheet's), and the
    gNBs' synchronization spread (``ClockModel.bs_sync_sigma_ns``, and its wander) for the bias states of
    ``sync_sigma_ns``. A whole ``config``/``imu`` object is left alone."""
    from toa5g.estimators import EskfConfig, estimator_options

    out = dict(options or {})
    specs = estimator_options(estimator)
    if specs is None or "config" in out or "imu" in out:
        return out
    default = EskfConfig()
    for key, value in clock_fields(clock).items():
        if key in specs and value != getattr(default, key) and not (key == "clock_drift0_sigma_ppb" and value <= 0):
            out.setdefault(key, value)  # (a drift known exactly, 0 ppb, is no prior the filters can take)
    return out


def clock_fields(clock: ClockModel) -> dict:
    """The ``EskfConfig`` clock fields that a deployment's ``clock`` declares: the UE oscillator, its drift's
    spread, the gNBs' synchronization σ (``ClockModel.bs_sync_sigma_ns``) and wander."""
    return {"clock_oscillator": clock.oscillator, "clock_drift0_sigma_ppb": clock.ue_drift0_sigma_ppb,
            "sync_sigma_ns": clock.bs_sync_sigma_ns, "sync_wander_ns": clock.bs_sync_wander_ns}
