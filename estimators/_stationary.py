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
from collections import deque

import numpy as np

FLOOR_FACTOR = 12.0
"""A quiet window's spreads are below this many times the sensor's white-noise spread (see the module)."""
VIBRATION_FACTOR = 4.0
"""The test arms once a window's high-frequency accelerometer spread exceeds this many times the floor."""
SENSOR_NOISE_DENSITIES = (2.0e-3, 1.7e-4)
"""(accelerometer [m/s²/√Hz], gyro [rad/s/√Hz]) white-noise densities assumed when none are given: the EuRoC
ADIS16448's (sensor.yaml)."""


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
        self._samples: deque[tuple[float, np.ndarray, np.ndarray]] = deque()
        self._t_first: float | None = None
        self.armed = False

    def thresholds(self, rate_hz: float) -> tuple[float, float]:
        """(accelerometer, gyro) spread thresholds at ``rate_hz``: the given ones, or ``FLOOR_FACTOR`` × the floor."""
        floor = FLOOR_FACTOR * math.sqrt(3.0 * rate_hz)
        return (self.accel_std_mps2 if self.accel_std_mps2 is not None else floor * self.accel_noise_density,
                self.gyro_std_radps if self.gyro_std_radps is not None else floor * self.gyro_noise_density)

    def add(self, t: float, w: np.ndarray, a: np.ndarray) -> None:
        """Append an IMU sample (time-ordered) and drop those older than the window."""
        if self._t_first is None:
            self._t_first = float(t)
        self._samples.append((float(t), w, a))
        while self._samples[0][0] < t - self.window_s:
            self._samples.popleft()

    def at_rest(self) -> bool:
        """True when the test is armed and the newest full window of samples is quiet on both sensors.

        Call it at every epoch (not only when a rest is plausible): it is also where the window is checked for the
        vibration that arms the test."""
        if self._t_first is None:
            return False
        samples = self._samples
        return self._quiet(samples[0][0], samples[-1][0], len(samples), lambda: np.array([s[2] for s in samples]),
                           lambda: np.array([s[1] for s in samples]))

    def _quiet(self, t_oldest: float, t_newest: float, n: int, accel, gyro) -> bool:
        """``at_rest`` for a window of ``n`` samples from ``t_oldest`` to ``t_newest``; ``accel()`` and ``gyro()``
        give its (n, 3) C-contiguous samples (asked for only when needed)."""
        if t_newest - self._t_first < self.window_s or n < 3:
            return False
        rate = (n - 1) / (t_newest - t_oldest)
        a = accel()
        if not self.armed:
            hf = float(np.linalg.norm(np.diff(a, axis=0).std(axis=0))) / math.sqrt(2.0)
            self.armed = hf > VIBRATION_FACTOR * math.sqrt(3.0 * rate) * self.accel_noise_density
            if not self.armed:
                return False
        accel_max, gyro_max = self.thresholds(rate)
        if not np.linalg.norm(a.std(axis=0)) < accel_max:
            return False
        return bool(np.linalg.norm(gyro().std(axis=0)) < gyro_max)


class RingRestDetector(RestDetector):
    """A ``RestDetector`` whose samples are a row of a ring buffer that someone else fills (the batched ESKF's, one
    row per vehicle: ``ring[k % L] = [t, ω (3), a (3)]`` for the k-th sample, ``count`` samples so far; it sets
    ``_t_first`` at the first). The same test on the same samples: the same answers, bit for bit."""

    def __init__(self, detector: RestDetector, ring: np.ndarray, count: np.ndarray, row: int) -> None:
        super().__init__(detector.window_s, detector.accel_std_mps2, detector.gyro_std_radps,
                         accel_noise_density=detector.accel_noise_density,
                         gyro_noise_density=detector.gyro_noise_density)
        self._ring, self._count, self._row = ring, count, row

    def add(self, t: float, w: np.ndarray, a: np.ndarray) -> None:
        raise TypeError("a RingRestDetector's samples are written into its ring buffer by its owner")

    def at_rest(self) -> bool:
        ring, count = self._ring[self._row], int(self._count[self._row])
        if self._t_first is None or count == 0:
            return False
        size = len(ring)
        head = count % size
        ordered = ring[:count] if count <= size else np.concatenate([ring[head:], ring[:head]])  # oldest first
        first = int(np.searchsorted(ordered[:, 0], ordered[-1, 0] - self.window_s))  # the window: t ≥ t_last − w
        if first == 0 and count > size:
            raise RuntimeError(f"rest test: its window of {self.window_s:g} s holds more than the ring's {size} "
                               "samples")
        window = ordered[first:]
        return self._quiet(float(window[0, 0]), float(window[-1, 0]), len(window),
                           lambda: np.ascontiguousarray(window[:, 4:7]), lambda: np.ascontiguousarray(window[:, 1:4]))
