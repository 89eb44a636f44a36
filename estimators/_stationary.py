"""Rest detection from the IMU, for zero-velocity updates (ZUPT).

A flying multirotor's IMU is never quiet: rotor vibration keeps the accelerometer's short-window
standard deviation near 1 m/s² or more and the gyro's above 0.05 rad/s (EuRoC, all three shared
flights: no 0.5 s window while moving went below 0.94 m/s² / 0.054 rad/s). On the pad with the rotors
idle or off both drop several times lower. So "quiet IMU" is a causal, vehicle-specific rest test.

The test is calibrated on the sensor's own white-noise floor: a window is quiet when its spreads are
below ``FLOOR_FACTOR`` (12) times the spread that white noise of the sensor's density alone gives at the
stream's sample rate (√3·N·√rate for the three axes). With the EuRoC ADIS16448 (sensor.yaml: 2.0e-3
m/s²/√Hz, 1.7e-4 rad/s/√Hz, 200 Hz) the floor is 0.049 m/s² and 0.0042 rad/s: the pad with the rotors
off measures 0.04 m/s² (V1_03's first 2.5 s), with the rotors idling 0.17-0.46 m/s² (V1_01, V2_02: 4-9×
the floor), and no window in flight comes below 0.94 m/s² (19×); 12× lies between. The same factor
carries to another IMU through its own density.

A quiet IMU means rest only on an IMU that vibrates when the rotors turn: a vibration-free synthetic IMU
is as quiet in smooth flight as on the pad (a datasheet-noise Lissajous flight, given zero-velocity updates
at its slow turning points, ends 5.9 m off). So the test is armed only once the stream has shown rotor
vibration: a window whose high-frequency accelerometer spread (of the sample-to-sample differences, /√2,
which leaves out the slow specific-force changes of flight) exceeds ``VIBRATION_FACTOR`` (4) times the floor.
EuRoC arms at once where the rotors idle on the pad (V1_01: 10×, V2_02: 5× in the first 0.5 s) and at
the spin-up where they are off (V1_03: 5× at 2.75 s, having shown 0.8-1.0× before); white noise at the
declared floor stays at 1×, so a vibration-free stream never arms. The estimators also require their own
speed to be small before they apply the update.
"""

from __future__ import annotations

import math

import numpy as np

from ._kernels import rest_spreads, ring_put

FLOOR_FACTOR = 12.0
"""A quiet window's spreads are below this many times the sensor's white-noise spread (see the module)."""
VIBRATION_FACTOR = 4.0
"""The test arms once a window's high-frequency accelerometer spread exceeds this many times the floor."""
SENSOR_NOISE_DENSITIES = (2.0e-3, 1.7e-4)
"""(accelerometer [m/s²/√Hz], gyro [rad/s/√Hz]) white-noise densities assumed when none are given: the EuRoC
ADIS16448's (sensor.yaml)."""
_RING_START = 256
"""Samples a detector's ring holds at first (0.5 s at 200 Hz fits; it doubles when a window needs more)."""


class RestDetector:
    """Quiet-IMU test over the last ``window_s`` seconds of samples.

    Args:
        window_s: window length [s]; the test is False until a full window has been seen.
        accel_std_mps2: the window's accelerometer spread (norm of the per-axis standard deviations)
            must be below this [m/s²]; None: ``FLOOR_FACTOR`` × √3 · ``accel_noise_density`` · √rate, with the
            rate measured from the samples.
        gyro_std_radps: the same for the gyro [rad/s]. Spreads, not means, are tested, so unknown
            biases do not matter.
        accel_noise_density, gyro_noise_density: the sensor's white-noise densities [m/s²/√Hz, rad/s/√Hz]
            (its datasheet or sensor.yaml, or measured at rest), for the thresholds left None and for arming.

    ``armed`` turns True once a window has shown rotor vibration (``VIBRATION_FACTOR``); until then nothing is rest.
    """

    def __init__(self, window_s: float, accel_std_mps2: float | None = None, gyro_std_radps: float | None = None,
                 *, accel_noise_density: float = SENSOR_NOISE_DENSITIES[0],
                 gyro_noise_density: float = SENSOR_NOISE_DENSITIES[1]) -> None:
        for name, value in (("window_s", window_s), ("accel_std_mps2", accel_std_mps2),
                            ("gyro_std_radps", gyro_std_radps), ("accel_noise_density", accel_noise_density),
                            ("gyro_noise_density", gyro_noise_density)):
            if value is not None and not (np.isfinite(value) and value > 0):
                raise ValueError(f"RestDetector {name} must be a finite number > 0, got {value!r}")
        self.window_s = float(window_s)
        self.accel_std_mps2 = accel_std_mps2
        self.gyro_std_radps = gyro_std_radps
        self.accel_noise_density = float(accel_noise_density)
        self.gyro_noise_density = float(gyro_noise_density)
        self._ring = np.zeros((_RING_START, 7))  # [t, ω (3), a (3)] of the k-th sample at k % L
        self._count = 0
        self._t_first: float | None = None
        self.armed = False

    def thresholds(self, rate_hz: float) -> tuple[float, float]:
        """(accelerometer, gyro) spread thresholds at ``rate_hz``: the given ones, or ``FLOOR_FACTOR`` × the floor."""
        floor = FLOOR_FACTOR * math.sqrt(3.0 * rate_hz)
        return (self.accel_std_mps2 if self.accel_std_mps2 is not None else floor * self.accel_noise_density,
                self.gyro_std_radps if self.gyro_std_radps is not None else floor * self.gyro_noise_density)

    def add(self, t: float, w: np.ndarray, a: np.ndarray) -> None:
        """Append an IMU sample (time-ordered); the ring doubles when the window would not fit in it."""
        if self._t_first is None:
            self._t_first = float(t)
        try:
            written = ring_put(self._ring, self._count, t, w, a, self.window_s)
        except TypeError:  # not float64 arrays of 3: convert, and check the time
            t, w, a = float(t), np.ascontiguousarray(w, float).reshape(3), np.ascontiguousarray(a, float).reshape(3)
            written = ring_put(self._ring, self._count, t, w, a, self.window_s)
        if not written:  # the sample it would overwrite is still in the window: twice the ring, oldest first
            ring, k = self._ring, self._count % len(self._ring)
            self._ring = np.concatenate([ring[k:], ring[:k], np.zeros_like(ring)])
            self._count = len(ring)
            ring_put(self._ring, self._count, t, w, a, self.window_s)
        self._count += 1

    def at_rest(self) -> bool:
        """True when the test is armed and the newest full window of samples is quiet on both sensors.

        Call it at every epoch (not only when a rest is plausible): it is also where the window is checked for the
        vibration that arms the test. The window's statistics are compiled (``rest_spreads``)."""
        if self._t_first is None:
            return False
        ring, count = self._samples()
        n, t_oldest, t_newest, hf, accel, gyro = rest_spreads(ring, count, self.window_s)
        if n < 0:
            raise RuntimeError(f"rest test: its window of {self.window_s:g} s holds more than the ring's "
                               f"{len(ring)} samples")
        if t_newest - self._t_first < self.window_s or n < 3:
            return False
        rate = (n - 1) / (t_newest - t_oldest)
        if not self.armed:
            self.armed = hf > VIBRATION_FACTOR * math.sqrt(3.0 * rate) * self.accel_noise_density
            if not self.armed:
                return False
        accel_max, gyro_max = self.thresholds(rate)
        return accel < accel_max and gyro < gyro_max

    def _samples(self) -> tuple[np.ndarray, int]:
        """The ring and the number of samples written to it."""
        return self._ring, self._count


class RingRestDetector(RestDetector):
    """A ``RestDetector`` whose samples are a row of a ring buffer that someone else fills (the batched ESKF's, one
    row per vehicle: ``ring[k % L] = [t, ω (3), a (3)]`` for the k-th sample, ``count`` samples so far; it sets
    ``_t_first`` at the first). The same test on the same samples: the same answers, bit for bit."""

    def __init__(self, detector: RestDetector, ring: np.ndarray, count: np.ndarray, row: int) -> None:
        super().__init__(detector.window_s, detector.accel_std_mps2, detector.gyro_std_radps,
                         accel_noise_density=detector.accel_noise_density,
                         gyro_noise_density=detector.gyro_noise_density)
        self._rings, self._counts, self._row = ring, count, row

    def add(self, t: float, w: np.ndarray, a: np.ndarray) -> None:
        raise TypeError("a RingRestDetector's samples are written into its ring buffer by its owner")

    def _samples(self) -> tuple[np.ndarray, int]:
        return self._rings[self._row], int(self._counts[self._row])
