"""Posterior Cramér–Rao bounds for IMU + range fusion on a known trajectory.

The ESKF's linear model is evaluated on the TRUE trajectory (true attitude, angular velocity and
specific force for F; true position for each range's H) and its covariance recursion is run: the
filtering bound. A Rauch–Tung–Striebel pass over the range epochs on the same model gives the
smoothing bound. Their RMS of sqrt(trace(P_position)) is the limit an estimator's ATE is compared
with (estimation reference, §2).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from toa5g.radio import SPEED_OF_LIGHT, ClockModel

from ._eskf import (
    POSITION_COLUMNS,
    ClockStates,
    EskfConfig,
    P,
    prior_covariance,
    process_noise_diagonal,
    range_rows,
    sync_spread,
)
from ._kernels import eskf_propagate_covariance, eskf_range_update, stacked_update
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
                   config: EskfConfig | None = None, p_ref: np.ndarray | None = None,
                   sigma_ref_m: np.ndarray | None = None, clock: ClockModel | None = None) -> PositionBound:
    """Filtering and smoothing position bounds for ranges (t_range, p_WA, sigma_m) along a true trajectory.

    Args:
        t: (N,) IMU ticks [s]; p_WB, q_WB (wxyz): the true pose there; w_WB_B, aproper_WB_B: the
            true (noise-free, bias-free) angular velocity and specific force in B.
        t_range: (M,) range times, sorted; p_WA: (M, 3) their BS positions; sigma_m: (M,) their sigmas.
        config: IMU noise densities and prior spread (default: the ESKF's).
        p_ref, sigma_ref_m: (M, 3) and (M,): for range differences (TDoA, or pseudoranges differenced against one
            of their epoch, which carries exactly the information of a free clock offset per epoch), each row's
            reference antenna and σ; the rows of one epoch are then one stacked update with the covariance
            diag(σ²) + σ_ref²·11ᵀ. None: independent ranges.
        clock: the rows are pseudoranges with a UE clock of this model (its offset and drift join the state as in
            the ESKF: the first epoch starts the clock, each later one is a stacked update of position and clock,
            the smoothing pass runs on the joint state). None: ranges with a known clock.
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
    # the clock block (``ClockStates``: the UE clock of pseudoranges, the gNBs' sync biases) once it has started, and
    # each row's gNB (and reference) as an index into the distinct antennas
    block: ClockStates | None = None
    sync = sync_spread(config)
    antennas = np.asarray(p_WA, float).reshape(-1, 3)
    if p_ref is not None:
        antennas = np.vstack([antennas, np.asarray(p_ref, float).reshape(-1, 3)])
    antenna_of = np.unique(antennas, axis=0, return_inverse=True)[1].reshape(-1)
    bs_of, ref_of = antenna_of[:len(t_range)], antenna_of[len(t_range):]
    t_now = t[0]

    def propagate(i: int, t_to: float) -> None:
        nonlocal cov, phi_acc, t_now
        dt = t_to - t_now
        if dt > 0:  # the ESKF's Φ and Q_d (compiled; ``transition`` is the reference), in place
            eskf_propagate_covariance(cov, phi_acc, R[i], w_WB_B[i], aproper_WB_B[i], dt, qc)
            t_now = t_to

    for i in range(len(t)):
        propagate(max(i - 1, 0), t[i])
        sig_f[i] = math.sqrt(cov[12, 12] + cov[13, 13] + cov[14, 14])  # read before the ranges at this tick (σ of δp)
        t_next = t[i + 1] if i + 1 < len(t) else np.inf
        while j < len(t_range) and t_range[j] < t_next:
            propagate(i, t_range[j])
            if not epochs_t or epochs_t[-1] != t_range[j]:
                epochs_t.append(t_range[j])
                pred.append(cov.copy())
                phis.append(phi_acc)
                post.append(None)
                phi_acc = np.eye(15)
            if clock is not None or p_ref is not None:  # the epoch's pseudoranges or differences in one update
                k = j
                while k < len(t_range) and t_range[k] == t_range[j]:
                    k += 1
                ids, refs = bs_of[j:k].tolist(), None if p_ref is None else ref_of[j:k].tolist()
                if block is None and (clock is not None or sync[0] > 0):  # the first epoch starts the block
                    block = ClockStates(clock, *sync)
                    block.t = t_range[j]
                    block.add_biases(np.unique(antenna_of).tolist())  # every gNB's bias at once: square RTS steps
                    if clock is not None:  # the UE clock from these pseudoranges (spent on it)
                        block.start(cov, p_range[j], p_WA[j:k], np.zeros(k - j), sigma_m[j:k], ids,
                                    config.clock_drift0_sigma_ppb * 1e-9 * SPEED_OF_LIGHT)
                        pred[-1] = post[-1] = block.joint(cov).copy()
                        phis[-1] = np.eye(len(pred[-1]))
                        j = k
                        continue
                J = range_rows(p_range[j], p_WA[j:k], None if p_ref is None else p_ref[j])[1]
                R_j = np.diag(sigma_m[j:k] ** 2) + (0.0 if p_ref is None else float(sigma_ref_m[j]) ** 2)
                if block is None:  # differences between synchronized gNBs
                    stacked_update(cov, np.zeros(15), J, POSITION_COLUMNS, R_j, np.zeros(k - j), -1.0)
                    post[-1] = cov.copy()
                    j = k
                    continue
                F = block.predict(phis[-1], t_range[j])
                cols, H, _ = block.rows(ids, refs, J)
                joint = block.joint(cov)
                pred[-1] = joint.copy()
                phis[-1] = _block_diag(phis[-1], F)
                stacked_update(joint, np.zeros(len(joint)), H, cols, R_j, np.zeros(k - j), -1.0)
                cov[:] = block.take(joint)
                post[-1] = block.joint(cov).copy()
                j = k
                continue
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


def _block_diag(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    out = np.zeros((len(a) + len(b),) * 2)
    out[:len(a), :len(a)], out[len(a):, len(a):] = a, b
    return out
