"""Posterior Cramér–Rao bounds for IMU + range fusion on a known trajectory.

The ESKF's linear model is evaluated on the TRUE trajectory (true attitude, angular velocity and
specific force for F; true position for each range's H) and its covariance recursion is run: the
filtering bound. A Rauch–Tung–Striebel pass over the range epochs on the same model gives the
smoothing bound. Their RMS of sqrt(trace(P_position)) is the limit an estimator's ATE is compared
with (estimation reference, §2).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ._eskf import EskfConfig, P, prior_covariance, process_noise_diagonal
from ._kernels import eskf_propagate_covariance, eskf_range_update
from ._so3 import quat_to_rot


@dataclass(frozen=True)
class PositionBound:
    """Position-error bounds along a run.

    Args:
        t_filter: (N,) IMU tick times; sigma_filter_m: (N,) sqrt(trace P_pos) of the filtering bound there.
        t_smooth: (M,) range epochs; sigma_smooth_m: (M,) the smoothing bound there.
    """

    t_filter: np.ndarray
    sigma_filter_m: np.ndarray
    t_smooth: np.ndarray
    sigma_smooth_m: np.ndarray

    def filter_rms_m(self, t_from: float | None = None) -> float:
        """RMS of the filtering bound (from ``t_from`` on) [m]: compare with the online ATE."""
        keep = slice(None) if t_from is None else self.t_filter >= t_from
        return float(np.sqrt(np.mean(self.sigma_filter_m[keep] ** 2)))

    def smooth_rms_m(self, t_from: float | None = None) -> float:
        """RMS of the smoothing bound [m]: compare with a smoother's ATE."""
        keep = slice(None) if t_from is None else self.t_smooth >= t_from
        return float(np.sqrt(np.mean(self.sigma_smooth_m[keep] ** 2)))


def position_bound(t: np.ndarray, p_WB: np.ndarray, q_WB: np.ndarray, w_WB_B: np.ndarray,
                   aproper_WB_B: np.ndarray, t_range: np.ndarray, p_WA: np.ndarray, sigma_m: np.ndarray,
                   config: EskfConfig | None = None) -> PositionBound:
    """Filtering and smoothing position bounds for ranges (t_range, p_WA, sigma_m) along a true trajectory.

    Args:
        t: (N,) IMU ticks [s]; p_WB, q_WB (wxyz): the true pose there; w_WB_B, aproper_WB_B: the
            true (noise-free, bias-free) angular velocity and specific force in B.
        t_range: (M,) range times, sorted; p_WA: (M, 3) their BS positions; sigma_m: (M,) their sigmas.
        config: IMU noise densities and prior spread (default: the ESKF's).
    """
    config = config or EskfConfig()
    t = np.asarray(t, float)
    R = np.ascontiguousarray(quat_to_rot(np.asarray(q_WB, float)))
    w_WB_B, aproper_WB_B = np.ascontiguousarray(w_WB_B, float), np.ascontiguousarray(aproper_WB_B, float)
    qc = process_noise_diagonal(config)
    cov = prior_covariance(config)
    t_range = np.asarray(t_range, float)
    p_range = np.column_stack([np.interp(t_range, t, p_WB[:, i]) for i in range(3)])
    sig_f = np.empty(len(t))
    epochs_t: list[float] = []
    pred: list[np.ndarray] = []
    post: list[np.ndarray] = []
    phis: list[np.ndarray] = []
    phi_acc = np.eye(15)
    j = 0  # next range
    t_now = t[0]

    def propagate(i: int, t_to: float) -> None:
        nonlocal cov, phi_acc, t_now
        dt = t_to - t_now
        if dt > 0:  # the ESKF's Φ and Q_d (compiled; ``transition`` is the reference), in place
            eskf_propagate_covariance(cov, phi_acc, R[i], w_WB_B[i], aproper_WB_B[i], dt, qc)
            t_now = t_to

    for i in range(len(t)):
        propagate(max(i - 1, 0), t[i])
        sig_f[i] = np.sqrt(np.trace(cov[P, P]))  # the online estimate is read before ranges at this tick
        t_next = t[i + 1] if i + 1 < len(t) else np.inf
        while j < len(t_range) and t_range[j] < t_next:
            propagate(i, t_range[j])
            if not epochs_t or epochs_t[-1] != t_range[j]:
                epochs_t.append(t_range[j])
                pred.append(cov.copy())
                phis.append(phi_acc)
                post.append(None)
                phi_acc = np.eye(15)
            diff = p_range[j] - p_WA[j]
            u = diff / np.linalg.norm(diff)
            ph = cov[:, P] @ u
            s = float(u @ ph[P]) + sigma_m[j] ** 2
            eskf_range_update(cov, ph / s, u, sigma_m[j] ** 2, False)  # P − PHᵀHP / S, symmetrized, in place
            post[-1] = cov.copy()  # cov is propagated in place from here on
            j += 1

    n = len(epochs_t)
    smooth = [None] * n
    if n:
        smooth[-1] = post[-1]
    for k in range(n - 2, -1, -1):
        gain = np.linalg.solve(pred[k + 1], phis[k + 1] @ post[k]).T
        smooth[k] = post[k] + gain @ (smooth[k + 1] - pred[k + 1]) @ gain.T
    sig_s = np.array([np.sqrt(np.trace(c[P, P])) for c in smooth])
    return PositionBound(t, sig_f, np.array(epochs_t), sig_s)
