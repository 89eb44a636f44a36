"""Built-in motions so that everything runs with no dataset download.

Positions are sums of sinusoids (exact v and a). The attitude is the one a quadrotor must fly:
body z along the required thrust a_WB − g_W, heading from a slow yaw profile (differential
flatness), so the synthetic accelerometer looks like a real multirotor's (mostly along body z).
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from toa5g.estimators import G_W, rot_to_quat
from toa5g.radio import unknown_name

from ._trajectory import Motion


class FlatMotion(Motion):
    """p(t) = c + Σ_k A_k sin(ω_k t + φ_k) per axis, yaw ψ(t) = ψ0 + Ψ sin(ω_ψ t), attitude by flatness.

    Args:
        name: label.
        center: (3,) centre c [m].
        amplitude, omega, phase: (3,) per-axis A [m], ω [rad/s], φ [rad].
        yaw_amplitude_rad, yaw_omega: the heading oscillation Ψ [rad] and ω_ψ [rad/s].
        duration_s: the motion runs over [0, duration_s].
        ramp_s: the motion starts from rest: the oscillation is scaled by a smooth ramp over the
            first ramp_s seconds (0: none).
    """

    def __init__(self, name: str, center, amplitude, omega, phase, yaw_amplitude_rad: float = 0.0,
                 yaw_omega: float = 0.0, duration_s: float = 60.0, ramp_s: float = 0.0) -> None:
        if not duration_s > 0:
            raise ValueError(f"duration_s must be > 0 s, got {duration_s!r}")
        self.name = name
        self.t_start, self.t_end = 0.0, float(duration_s)
        self.c, self.A, self.w, self.phi = (np.asarray(x, float) for x in (center, amplitude, omega, phase))
        self.psi_amp, self.psi_w = float(yaw_amplitude_rad), float(yaw_omega)
        self.ramp_s = float(ramp_s)

    def _ramp(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """s(t) rising 0 → 1 over [0, ramp_s] and its derivatives.

        A septic smoothstep: continuous up to the third derivative, so jerk, and with it the body
        rate of the flat attitude, stays continuous (angular acceleration stays finite).
        """
        if self.ramp_s <= 0:
            one = np.ones_like(t)
            return one, 0 * one, 0 * one
        x = np.clip(t / self.ramp_s, 0.0, 1.0)
        inside = (t > 0) & (t < self.ramp_s)
        s = 35 * x**4 - 84 * x**5 + 70 * x**6 - 20 * x**7
        ds = np.where(inside, (140 * x**3 - 420 * x**4 + 420 * x**5 - 140 * x**6) / self.ramp_s, 0.0)
        dds = np.where(inside, (420 * x**2 - 1680 * x**3 + 2100 * x**4 - 840 * x**5) / self.ramp_s**2, 0.0)
        return s, ds, dds

    def position(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        arg = np.outer(t, self.w) + self.phi
        f = self.A * np.sin(arg)
        df = self.A * self.w * np.cos(arg)
        ddf = -self.A * self.w**2 * np.sin(arg)
        s, ds, dds = (x[:, None] for x in self._ramp(t))
        return self.c + s * f, ds * f + s * df, dds * f + 2 * ds * df + s * ddf

    def orientation(self, t: np.ndarray) -> np.ndarray:
        _, _, a = self.position(t)
        z_B = a - G_W
        z_B /= np.linalg.norm(z_B, axis=1, keepdims=True)
        psi = self.psi_amp * np.sin(self.psi_w * t)
        x_C = np.stack([np.cos(psi), np.sin(psi), np.zeros_like(psi)], axis=1)
        y_B = np.cross(z_B, x_C)
        y_B /= np.linalg.norm(y_B, axis=1, keepdims=True)
        x_B = np.cross(y_B, z_B)
        return rot_to_quat(np.stack([x_B, y_B, z_B], axis=2))  # columns are the body axes in W


def _hover(duration_s: float) -> Motion:
    return FlatMotion("hover", [0, 0, 1], [0, 0, 0], [0, 0, 0], [0, 0, 0], duration_s=duration_s)


def _circle(duration_s: float) -> Motion:
    w = 0.6  # 1.5 m radius at 0.6 rad/s: 0.9 m/s, 0.54 m/s² centripetal
    return FlatMotion("circle", [0, 0, 1.2], [1.5, 1.5, 0], [w, w, 0], [np.pi / 2, 0, 0],
                      yaw_amplitude_rad=0.3, yaw_omega=0.2, duration_s=duration_s, ramp_s=3.0)


def _figure8(duration_s: float) -> Motion:
    w = 0.5
    return FlatMotion("figure8", [0, 0, 1.2], [2.0, 1.2, 0.2], [w, 2 * w, w], [0, 0, np.pi / 2],
                      yaw_amplitude_rad=0.4, yaw_omega=0.25, duration_s=duration_s, ramp_s=3.0)


def _lissajous(duration_s: float) -> Motion:
    # EuRoC-like: fills most of the Vicon room (±2.5 × ±2 × 0.6 m around 1.3 m height) with speeds
    # of 0.5-1.6 m/s (EuRoC V1/V2 mean 0.4-0.9 m/s) and yaw swings of ±0.8 rad.
    return FlatMotion("lissajous", [0, 0, 1.3], [2.5, 2.0, 0.6], [0.35, 0.47, 0.61], [0, 0.8, 1.9],
                      yaw_amplitude_rad=0.8, yaw_omega=0.15, duration_s=duration_s, ramp_s=4.0)


def _factory_aisle(duration_s: float) -> Motion:
    # The built-in factory hall's 5 m central aisle: ±6 m along it, ±1.5 m across, 1.0-2.0 m high (up to
    # 1.2 m/s); the racks (|y| > 2.6 m) and pillars (|x| = 8.5 m) are never closer than 1 m.
    return FlatMotion("factory-aisle", [0, 0, 1.5], [6.0, 1.5, 0.5], [0.2, 0.35, 0.3], [0, 0.5, 1.0],
                      yaw_amplitude_rad=0.5, yaw_omega=0.1, duration_s=duration_s, ramp_s=10.0)


def _factory_loop(duration_s: float) -> Motion:
    # Round the factory's north rack (x ±7 m, y 2.6-3.8 m): down the central aisle, back along the north wall,
    # 7.8 m × 2.3 m semi-axes about (0, 3.2) m, ≥ 0.4 m from the rack corners and the pillars, up to 1.2 m/s.
    # No ramp: it would start at the centre, inside the rack; the loop starts at speed at its east end.
    w = 0.15
    return FlatMotion("factory-loop", [0, 3.2, 1.5], [7.8, 2.3, 0.3], [w, w, 2 * w], [np.pi / 2, 0, 0],
                      yaw_amplitude_rad=0.3, yaw_omega=0.1, duration_s=duration_s)


BUILTIN_MOTIONS: dict[str, tuple[Callable[[float], Motion], float]] = {
    "hover": (_hover, 30.0),
    "circle": (_circle, 60.0),
    "figure8": (_figure8, 60.0),
    "lissajous": (_lissajous, 60.0),
    "factory-aisle": (_factory_aisle, 90.0),
    "factory-loop": (_factory_loop, 90.0),
}
"""name → (factory(duration_s), default duration [s])."""


def builtin_motion(name: str, duration_s: float | None = None) -> Motion:
    """The built-in motion ``name`` over ``duration_s`` (default: its own)."""
    try:
        factory, default = BUILTIN_MOTIONS[name]
    except KeyError:
        raise unknown_name("built-in trajectory", name, BUILTIN_MOTIONS) from None
    return factory(default if duration_s is None else duration_s)
