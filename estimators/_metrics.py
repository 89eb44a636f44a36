"""Trajectory metrics with evo's definitions: ATE (raw and SE(3)-aligned), per-axis RMSE, RPE.

Arrays state their convention: ``positions_xyz`` (N, 3) [m], ``orientations_quat_wxyz`` (N, 4).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ._so3 import quat_conj, quat_mul, quat_to_rot, rotation_angle


def associate(t_est: np.ndarray, t_ref: np.ndarray, max_diff: float = 0.01) -> tuple[np.ndarray, np.ndarray]:
    """Index pairs (i_est, i_ref) of nearest timestamps within ``max_diff`` [s].

    Both stamp arrays must be sorted. Each estimate is matched to its nearest reference stamp.
    """
    t_est = np.asarray(t_est, float)
    t_ref = np.asarray(t_ref, float)
    if len(t_ref) == 0 or len(t_est) == 0:
        raise ValueError("cannot associate an empty trajectory")
    j = np.clip(np.searchsorted(t_ref, t_est), 1, len(t_ref) - 1) if len(t_ref) > 1 else np.zeros(len(t_est), int)
    if len(t_ref) > 1:
        j = np.where(np.abs(t_ref[j - 1] - t_est) <= np.abs(t_ref[j] - t_est), j - 1, j)
    ok = np.abs(t_ref[j] - t_est) <= max_diff
    if not np.any(ok):
        raise ValueError(f"no timestamps of the two trajectories are within max_diff={max_diff} s")
    return np.nonzero(ok)[0], j[ok]


def ate(positions_xyz_est: np.ndarray, positions_xyz_ref: np.ndarray) -> float:
    """Absolute trajectory error: RMSE of ‖p_est − p_ref‖ over associated poses [m], no alignment."""
    e = np.asarray(positions_xyz_est, float) - np.asarray(positions_xyz_ref, float)
    return float(np.sqrt(np.mean(np.sum(e * e, axis=1))))


def rmse_xyz(positions_xyz_est: np.ndarray, positions_xyz_ref: np.ndarray) -> np.ndarray:
    """Per-axis RMSE (E_x, E_y, E_z) [m] as in the paper."""
    e = np.asarray(positions_xyz_est, float) - np.asarray(positions_xyz_ref, float)
    return np.sqrt(np.mean(e * e, axis=0))


def umeyama_se3(positions_xyz_est: np.ndarray, positions_xyz_ref: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Rigid (R, t) minimising Σ‖R p_est + t − p_ref‖² (Umeyama 1991, no scale)."""
    x = np.asarray(positions_xyz_est, float)
    y = np.asarray(positions_xyz_ref, float)
    mx, my = x.mean(axis=0), y.mean(axis=0)
    cov = (y - my).T @ (x - mx) / len(x)
    U, _, Vt = np.linalg.svd(cov)
    S = np.eye(3)
    if np.linalg.det(U) * np.linalg.det(Vt) < 0:
        S[2, 2] = -1.0
    R = U @ S @ Vt
    return R, my - R @ mx


def ate_se3(positions_xyz_est: np.ndarray, positions_xyz_ref: np.ndarray) -> float:
    """ATE after SE(3) Umeyama alignment of the estimate onto the reference [m]."""
    R, t = umeyama_se3(positions_xyz_est, positions_xyz_ref)
    return ate(np.asarray(positions_xyz_est) @ R.T + t, positions_xyz_ref)


@dataclass(frozen=True)
class RelativePoseError:
    """RPE statistics over pose pairs (i, i + delta).

    Attributes: translation_rmse_m, rotation_rmse_deg, delta, delta_unit ("frames"), n_pairs.
    """

    translation_rmse_m: float
    rotation_rmse_deg: float
    delta: int
    delta_unit: str
    n_pairs: int


def rpe(
    positions_xyz_est: np.ndarray,
    orientations_quat_wxyz_est: np.ndarray,
    positions_xyz_ref: np.ndarray,
    orientations_quat_wxyz_ref: np.ndarray,
    delta: int = 1,
    all_pairs: bool = False,
) -> RelativePoseError:
    """Relative pose error over associated poses, as evo's ``evo_rpe`` (delta in frames).

    For pairs (i, j = i + delta): E = (Q_i⁻¹Q_j)⁻¹(P_i⁻¹P_j) with Q the reference and P the
    estimate; the translation error is ‖t_E‖ and the rotation error the angle of R_E. Without
    ``all_pairs`` the pairs are consecutive (0, δ), (δ, 2δ), ... like evo.
    """
    if delta < 1:
        raise ValueError(f"delta must be >= 1 frame, got {delta!r}")
    n = len(positions_xyz_est)
    if n <= delta:
        raise ValueError(f"RPE with delta={delta} frames needs more than {delta} poses, got {n}")
    if all_pairs:
        i = np.arange(0, n - delta)
        j = i + delta
    else:
        ids = np.arange(0, n, delta)
        i, j = ids[:-1], ids[1:]
    pe, qe = np.asarray(positions_xyz_est, float), np.asarray(orientations_quat_wxyz_est, float)
    pr, qr = np.asarray(positions_xyz_ref, float), np.asarray(orientations_quat_wxyz_ref, float)
    Re_i, Rr_i = quat_to_rot(qe[i]), quat_to_rot(qr[i])
    # relative motions in the frame of pose i
    t_est = np.einsum("nji,nj->ni", Re_i, pe[j] - pe[i])
    t_ref = np.einsum("nji,nj->ni", Rr_i, pr[j] - pr[i])
    q_est = quat_mul(quat_conj(qe[i]), qe[j])
    q_ref = quat_mul(quat_conj(qr[i]), qr[j])
    # E = ref_rel⁻¹ · est_rel: translation R_ref_relᵀ (t_est − t_ref), rotation q_ref_rel* ⊗ q_est_rel
    R_ref_rel = quat_to_rot(q_ref)
    t_err = np.einsum("nji,nj->ni", R_ref_rel, t_est - t_ref)
    ang = np.degrees(rotation_angle(quat_mul(quat_conj(q_ref), q_est)))
    return RelativePoseError(
        translation_rmse_m=float(np.sqrt(np.mean(np.sum(t_err**2, axis=1)))),
        rotation_rmse_deg=float(np.sqrt(np.mean(ang**2))),
        delta=int(delta),
        delta_unit="frames",
        n_pairs=len(i),
    )


def timing_stats(durations_s: np.ndarray) -> dict[str, float]:
    """Median, mean, std and 95th percentile of call durations, in milliseconds (None without calls)."""
    d = np.asarray(durations_s, float) * 1e3
    if len(d) == 0:  # None, not NaN: the summaries are JSON
        return {"n": 0, "median_ms": None, "mean_ms": None, "std_ms": None, "p95_ms": None}
    return {"n": len(d), "median_ms": float(np.median(d)), "mean_ms": float(np.mean(d)),
            "std_ms": float(np.std(d)), "p95_ms": float(np.percentile(d, 95))}
