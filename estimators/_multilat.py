"""Single-epoch multilateration: Gauss–Newton on the ranges of one epoch, no IMU (the ``multilat`` baseline).

Each epoch's fix starts from the previous one and minimizes Σ ((z_k − ‖p − p_WA,k‖) / σ_k)²; its
covariance is (Jᵀ W J)⁻¹ from the geometry (PDOP·σ). Orientation is held at the prior and the velocity
is the difference of consecutive fixes. Epochs with fewer than 4 ranges or an ill-conditioned
geometry are skipped and counted in ``n_rejected``. Pseudoranges add the epoch's clock offset c·b as a fourth
unknown (5 ranges needed), TDoA rows are solved with their shared-reference covariance; RTT rows are ranges.
"""

from __future__ import annotations

import numpy as np

from toa5g.radio import SPEED_OF_LIGHT, RangeMeasurement

from ._eskf import range_rows
from ._messages import InitialState, Message, StateEstimate
from ._registry import check_kind, check_time, usable_range

_UNKNOWN_SIGMA = 1e3  # 1-sigma reported for the states a fix does not observe


def gauss_newton_fix(p0: np.ndarray, p_WA: np.ndarray, z: np.ndarray, sigma: np.ndarray,
                     iterations: int = 10, tol_m: float = 1e-6) -> tuple[np.ndarray, np.ndarray] | None:
    """(position, 3x3 covariance) from ranges ``z`` (K,) to ``p_WA`` (K, 3), or None if ill-posed."""
    if len(z) < 4:
        return None
    p = np.array(p0, dtype=float)
    w = 1.0 / np.asarray(sigma, float) ** 2
    for _ in range(iterations):
        diff = p - p_WA
        d = np.linalg.norm(diff, axis=1)
        if np.any(d < 1e-9):
            return None
        J = diff / d[:, None]
        info = J.T @ (w[:, None] * J)
        if np.linalg.cond(info) > 1e10:
            return None
        step = np.linalg.solve(info, J.T @ (w * (z - d)))
        p = p + step
        if np.linalg.norm(step) < tol_m:
            break
    diff = p - p_WA
    J = diff / np.linalg.norm(diff, axis=1)[:, None]
    return p, np.linalg.inv(J.T @ (w[:, None] * J))


def clock_free_fix(p0: np.ndarray, zs: list[RangeMeasurement], iterations: int = 10,
                   tol_m: float = 1e-6) -> tuple[np.ndarray, np.ndarray, float] | None:
    """(position, 3x3 covariance, clock offset c·b [m] or 0) from one epoch's pseudoranges (position and c·b
    unknown) or TDoA rows of one reference (covariance diag(σ²) + σ_ref²·11ᵀ); None if ill-posed (fewer rows than
    unknowns + 1, an antenna on the UE, or a degenerate geometry)."""
    pseudo = zs[0].kind == "pseudorange"
    if pseudo:
        rows = [z for z in zs if z.kind == "pseudorange"]
        W = np.diag([1.0 / z.sigma ** 2 for z in rows])
        ref = None
    else:
        rows = [z for z in zs if z.kind == "tdoa" and z.ref_id == zs[0].ref_id]
        W = np.linalg.inv(np.diag([z.sigma ** 2 for z in rows]) + rows[0].sigma_ref ** 2)
        ref = np.asarray(rows[0].p_WA_ref, float)
    n = 4 if pseudo else 3
    if len(rows) < n + 1:
        return None
    p_WA, z = np.array([r.p_WA for r in rows], float), np.array([r.range for r in rows])
    x = np.append(np.array(p0, float), 0.0)
    if pseudo:  # start the clock where the ranges put it
        x[3] = float(np.mean(z - np.linalg.norm(x[:3] - p_WA, axis=1)))
    for _ in range(iterations):
        near_ref = ref is not None and np.linalg.norm(x[:3] - ref) < 1e-9
        if near_ref or np.linalg.norm(x[:3] - p_WA, axis=1).min() < 1e-9:
            return None
        h, Jp = range_rows(x[:3], p_WA, ref)
        J = np.column_stack([Jp, np.ones(len(rows))]) if pseudo else Jp
        info = J.T @ W @ J
        if np.linalg.cond(info) > 1e10:
            return None
        step = np.linalg.solve(info, J.T @ W @ (z - h - (x[3] if pseudo else 0.0)))
        x[:n] += step
        if np.linalg.norm(step) < tol_m:
            break
    h, Jp = range_rows(x[:3], p_WA, ref)
    J = np.column_stack([Jp, np.ones(len(rows))]) if pseudo else Jp
    cov = np.linalg.inv(J.T @ W @ J)
    return x[:3], cov[:3, :3], float(x[3])


class Multilateration:
    """Per-epoch position fixes from the ranges alone (see the module docstring)."""

    def __init__(self, initial: InitialState) -> None:
        self._t = float(initial.t)
        self._p = initial.p_WB.copy()
        self._q = initial.q_WB.copy()
        self._v = initial.v_WB.copy()
        self._cov = np.diag(np.full(15, _UNKNOWN_SIGMA ** 2))
        self._epoch: list[RangeMeasurement] = []
        self._fix_t: float | None = None
        self._clock: list[tuple[float, float]] = []
        self.n_rejected = 0

    def process(self, message: Message) -> None:
        check_time(self._t, message.t, type(message).__name__)
        if self._epoch and message.t > self._epoch[0].t:
            self._solve()
        self._t = float(message.t)
        if isinstance(message, RangeMeasurement):
            check_kind("multilat", message, ("toa", "rtt", "pseudorange", "tdoa"))
            if usable_range(message) and (message.kind != "tdoa" or message.p_WA_ref is not None):
                self._epoch.append(message)
            else:
                self.n_rejected += 1

    def estimate(self) -> StateEstimate:
        return StateEstimate(self._t, self._p.copy(), self._q.copy(), self._v.copy(), np.zeros(3), np.zeros(3),
                             self._cov.copy())

    def clock_estimates(self) -> tuple[np.ndarray, np.ndarray, None]:
        """(t, UE clock offset [s], drift: None) of each pseudorange fix."""
        arr = np.array(self._clock, float).reshape(-1, 2)
        return arr[:, 0], arr[:, 1], None

    def _solve(self) -> None:
        zs, self._epoch = self._epoch, []
        if zs[0].kind in ("pseudorange", "tdoa"):
            fix = clock_free_fix(self._p, zs)
            if fix is not None and zs[0].kind == "pseudorange":
                self._clock.append((zs[0].t, fix[2] / SPEED_OF_LIGHT))
            fix = None if fix is None else fix[:2]
        else:
            fix = gauss_newton_fix(self._p, np.array([z.p_WA for z in zs]), np.array([z.range for z in zs]),
                                   np.array([z.sigma for z in zs]))
        if fix is None:
            self.n_rejected += len(zs)
            return
        p, cov = fix
        if self._fix_t is not None and zs[0].t > self._fix_t:
            self._v = (p - self._p) / (zs[0].t - self._fix_t)
        self._p, self._fix_t = p, zs[0].t
        self._cov[12:15, 12:15] = cov
