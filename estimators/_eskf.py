"""The paper's 15-state error-state Kalman filter (ESKF) for IMU + ToA ranges.

Nominal state [q_WB, b_g, v_WB, b_a, p_WB]; error state δx = [δθ, δb_g, δv, δb_a, δp] in the
paper's order (its Eq. "err-state"). Attitude error is local: R_WB = R̂_WB·Exp(δθ), so the paper's
F and G are used with R̂ meaning R_WB (its R̂ᵀ multiplies body vectors into W):

    δθ̇ = −[ω̂]×δθ − δb_g − n_g            ω̂ = ω_m − b_g
    δv̇ = −R̂[â]×δθ − R̂ δb_a − R̂ n_a      â = a_m − b_a
    δṗ = δv,  δḃ_g = n_wg,  δḃ_a = n_wa

Propagation is discrete: Φ = I + FΔt + ½(FΔt)², Q_d = G Q_c Gᵀ Δt with the continuous densities²
(the estimation reference, §3: as accurate as the paper's RK4-Lyapunov and faster). Each IMU
sample is held over the interval that follows it; a range is applied at its exact time (the held
sample propagates the filter up to it). Range update: h = ‖p − p_WA‖, H = [0₁ₓ₁₂, (p̂ − p_WA)ᵀ/d],
one scalar update per range (sequential, relinearized), with the symmetric covariance form.
Earth rotation is neglected (as in the paper).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from toa5g.radio import RangeMeasurement

from ._messages import GroundTruth, ImuSample, InitialState, Message, StateEstimate
from ._registry import check_time
from ._so3 import quat_mul_exp_single, quat_to_rot_single, skew

G_W = np.array([0.0, 0.0, -9.81])
"""Gravity in W [m/s²]."""

TH, BG, V, BA, P = slice(0, 3), slice(3, 6), slice(6, 9), slice(9, 12), slice(12, 15)


@dataclass(frozen=True, kw_only=True)
class EskfConfig:
    """Noise densities and the prior's spread.

    The default densities are inflated over the ADIS16448 datasheet to cover the rotor vibration
    of real in-flight IMU data (about 1 m/s² and 0.04 rad/s at 200 Hz, see the EuRoC reference).

    Args:
        gyro_noise_density: [rad/s/√Hz]. gyro_random_walk: [rad/s²/√Hz].
        accel_noise_density: [m/s²/√Hz]. accel_random_walk: [m/s³/√Hz].
        sigma_p0_m, sigma_v0_mps, sigma_theta0_rad, sigma_bg0_radps, sigma_ba0_mps2: 1-sigma of the
            prior on position, velocity, attitude, gyro bias and accelerometer bias.
        gate_chi2: reject a range whose normalized squared innovation exceeds this (None: keep all).
    """

    gyro_noise_density: float = 4.0e-3
    gyro_random_walk: float = 1.0e-4
    accel_noise_density: float = 8.0e-2
    accel_random_walk: float = 3.0e-3
    sigma_p0_m: float = 0.2
    sigma_v0_mps: float = 0.2
    sigma_theta0_rad: float = 0.05
    sigma_bg0_radps: float = 0.05
    sigma_ba0_mps2: float = 0.2
    gate_chi2: float | None = None

    def __post_init__(self) -> None:
        for name, value in vars(self).items():
            if name == "gate_chi2":
                if value is not None and not value > 0:
                    raise ValueError(f"gate_chi2 must be > 0 or None, got {value!r}")
            elif not (np.isfinite(value) and value > 0):
                raise ValueError(f"EskfConfig.{name} must be a finite number > 0, got {value!r}")


class Eskf:
    """Error-state Kalman filter fusing IMU samples and ToA ranges (the paper's ESKF)."""

    def __init__(self, initial: InitialState, config: EskfConfig | None = None) -> None:
        self.config = config = config or EskfConfig()
        self._t = float(initial.t)
        self._q = initial.q_WB.copy()
        self._R = quat_to_rot_single(self._q)
        self._b_g = initial.b_g.copy()
        self._v = initial.v_WB.copy()
        self._b_a = initial.b_a.copy()
        self._p = initial.p_WB.copy()
        sig = np.repeat(
            [config.sigma_theta0_rad, config.sigma_bg0_radps, config.sigma_v0_mps,
             config.sigma_ba0_mps2, config.sigma_p0_m], 3
        )
        self._P = np.diag(sig**2)
        # Continuous white-noise densities² per error block (isotropic, so G Q_c Gᵀ needs no R).
        self._qc = np.zeros(15)
        self._qc[TH] = config.gyro_noise_density**2
        self._qc[BG] = config.gyro_random_walk**2
        self._qc[V] = config.accel_noise_density**2
        self._qc[BA] = config.accel_random_walk**2
        self._imu: tuple[np.ndarray, np.ndarray] | None = None
        self.n_rejected = 0

    # -- protocol -----------------------------------------------------------------------------
    def process(self, message: Message) -> None:
        """Propagate with an IMU sample or update with a range; other messages are ignored."""
        if isinstance(message, ImuSample):
            check_time(self._t, message.t, "IMU sample")
            self._propagate_to(message.t)
            self._imu = (np.asarray(message.w_WB_B, float), np.asarray(message.aproper_WB_B, float))
        elif isinstance(message, RangeMeasurement):
            check_time(self._t, message.t, "range")
            self._propagate_to(message.t)
            self._update_range(message)

    def estimate(self) -> StateEstimate:
        """The current state and its error covariance (copies)."""
        return StateEstimate(self._t, self._p.copy(), self._q.copy(), self._v.copy(),
                             self._b_g.copy(), self._b_a.copy(), self._P.copy())

    # -- internals ----------------------------------------------------------------------------
    def _propagate_to(self, t: float) -> None:
        dt = t - self._t
        if dt <= 0.0 or self._imu is None:
            self._t = max(self._t, t)
            return
        w_m, a_m = self._imu
        w = w_m - self._b_g
        a = a_m - self._b_a
        R = self._R
        acc_W = R @ a + G_W
        # Jacobian F (continuous) and Φ = I + FΔt + ½(FΔt)².
        F = np.zeros((15, 15))
        F[TH, TH] = -skew(w)
        F[TH, BG] = -np.eye(3)
        F[V, TH] = -R @ skew(a)
        F[V, BA] = -R
        F[P, V] = np.eye(3)
        Fdt = F * dt
        Phi = np.eye(15) + Fdt + 0.5 * (Fdt @ Fdt)
        self._P = Phi @ self._P @ Phi.T
        self._P[np.diag_indices(15)] += self._qc * dt
        # Nominal state (exact for constant ω and a over the interval in the body frame).
        self._p = self._p + self._v * dt + 0.5 * acc_W * dt * dt
        self._v = self._v + acc_W * dt
        self._q = quat_mul_exp_single(self._q, w * dt)
        self._R = quat_to_rot_single(self._q)
        self._t = t

    def _update_range(self, z: RangeMeasurement) -> None:
        diff = self._p - z.p_WA
        d = float(np.linalg.norm(diff))
        if d < 1e-6:
            return  # the UE sits on the antenna: no direction, no information
        u = diff / d  # H[P] = uᵀ
        PH = self._P[:, P] @ u
        S = float(u @ PH[P]) + z.sigma**2
        r = z.range - d
        if self.config.gate_chi2 is not None and r * r / S > self.config.gate_chi2:
            self.n_rejected += 1
            return
        K = PH / S
        self._P = self._P - np.outer(K, PH)
        self._P = 0.5 * (self._P + self._P.T)
        self._inject(K * r)

    def _inject(self, dx: np.ndarray) -> None:
        self._q = quat_mul_exp_single(self._q, dx[TH])
        self._R = quat_to_rot_single(self._q)
        self._b_g = self._b_g + dx[BG]
        self._v = self._v + dx[V]
        self._b_a = self._b_a + dx[BA]
        self._p = self._p + dx[P]


class DeadReckoning(Eskf):
    """IMU-only integration from the prior (the ``imu`` baseline): ranges are ignored."""

    def process(self, message: Message) -> None:
        if isinstance(message, RangeMeasurement):
            check_time(self._t, message.t, "range")
            return
        super().process(message)


class TruthEstimator:
    """Reports the latest GroundTruth message (the ``truth`` baseline, an upper bound)."""

    def __init__(self, initial: InitialState) -> None:
        self._t = float(initial.t)
        self._state = StateEstimate(initial.t, initial.p_WB, initial.q_WB, initial.v_WB,
                                    initial.b_g, initial.b_a, None)

    def process(self, message: Message) -> None:
        check_time(self._t, message.t, type(message).__name__)
        self._t = float(message.t)
        if isinstance(message, GroundTruth):
            s = self._state
            self._state = StateEstimate(message.t, np.array(message.p_WB, float),
                                        np.array(message.q_WB, float), np.array(message.v_WB, float),
                                        s.b_g, s.b_a, None)

    def estimate(self) -> StateEstimate:
        return self._state

