"""Single-epoch multilateration: Gauss–Newton on the ranges of one epoch, no IMU (the ``multilat`` baseline).

Each epoch's fix starts from the previous one and minimizes Σ ((z_k − ‖p − p_WA,k‖) / σ_k)²; its
covariance is (Jᵀ W J)⁻¹ from the geometry (PDOP·σ). Orientation is held at the prior and the velocity
is the difference of consecutive fixes. Epochs with fewer than 4 ranges or an ill-conditioned
geometry are skipped and counted in ``n_rejected``.
"""

from __future__ import annotations

import numpy as np

from toa5g.radio import RangeMeasurement

from ._messages import InitialState, Message, StateEstimate
from ._registry import check_time, usable_range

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
        self.n_rejected = 0

    def process(self, message: Message) -> None:
        check_time(self._t, message.t, type(message).__name__)
        if self._epoch and message.t > self._epoch[0].t:
            self._solve()
        self._t = float(message.t)
        if isinstance(message, RangeMeasurement):
            if usable_range(message):
                self._epoch.append(message)
            else:
                self.n_rejected += 1

    def estimate(self) -> StateEstimate:
        return StateEstimate(self._t, self._p.copy(), self._q.copy(), self._v.copy(), np.zeros(3), np.zeros(3),
                             self._cov.copy())

    def _solve(self) -> None:
        zs, self._epoch = self._epoch, []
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
