"""Rest detection from the IMU, for zero-velocity updates (ZUPT).

A flying multirotor's IMU is never quiet: rotor vibration keeps the accelerometer's short-window
standard deviation near 1 m/s² or more and the gyro's above 0.05 rad/s (EuRoC, all three shared
flights: no 0.5 s window while moving went below 0.94 m/s² / 0.054 rad/s). On the pad with the rotors
idle or off both drop several times lower. So "quiet IMU" is a causal, vehicle-specific rest test.

It is not one for a vibration-free synthetic IMU: in slow, smooth flight such an IMU is quiet too.
The estimators therefore also require their own speed to be small before they apply the update.
"""

from __future__ import annotations

from collections import deque

import numpy as np


class RestDetector:
    """Quiet-IMU test over the last ``window_s`` seconds of samples.

    Args:
        window_s: window length [s]; the test is False until a full window has been seen.
        accel_std_mps2: the window's accelerometer spread (norm of the per-axis standard deviations)
            must be below this [m/s²].
        gyro_std_radps: the same for the gyro [rad/s]. Spreads, not means, are tested, so unknown
            biases do not matter.
    """

    def __init__(self, window_s: float, accel_std_mps2: float, gyro_std_radps: float) -> None:
        for name, value in (("window_s", window_s), ("accel_std_mps2", accel_std_mps2),
                            ("gyro_std_radps", gyro_std_radps)):
            if not (np.isfinite(value) and value > 0):
                raise ValueError(f"RestDetector {name} must be a finite number > 0, got {value!r}")
        self.window_s = float(window_s)
        self.accel_std_mps2 = float(accel_std_mps2)
        self.gyro_std_radps = float(gyro_std_radps)
        self._samples: deque[tuple[float, np.ndarray, np.ndarray]] = deque()
        self._t_first: float | None = None

    def add(self, t: float, w: np.ndarray, a: np.ndarray) -> None:
        """Append an IMU sample (time-ordered) and drop those older than the window."""
        if self._t_first is None:
            self._t_first = float(t)
        self._samples.append((float(t), w, a))
        while self._samples[0][0] < t - self.window_s:
            self._samples.popleft()

    def at_rest(self) -> bool:
        """True when the newest full window of samples is quiet on both sensors."""
        if self._t_first is None or self._samples[-1][0] - self._t_first < self.window_s or len(self._samples) < 3:
            return False
        w = np.array([s[1] for s in self._samples])
        a = np.array([s[2] for s in self._samples])
        return bool(np.linalg.norm(a.std(axis=0)) < self.accel_std_mps2
                    and np.linalg.norm(w.std(axis=0)) < self.gyro_std_radps)
