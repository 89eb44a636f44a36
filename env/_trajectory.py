"""Trajectories (sampled poses) and motions (smooth kinematics at any time).

A :class:`Trajectory` is what a dataset holds: stamped poses, maybe velocities. A :class:`Motion`
yields p, v, a, R, w_WB_B and angular acceleration at any t; replay puts MuJoCo in that state.
:class:`SplineMotion` fits a trajectory with penalized cubic smoothing splines
(``scipy.interpolate.make_smoothing_spline``, fixed λ): Vicon noise is small in position but is
amplified by ω² when differentiated twice, so an interpolating spline would give accelerations
that are mostly noise. The penalty (λ = 1e-6 by default) removes < 0.05 mm of position and
leaves the velocity within 2.2-2.5 mm/s RMS of EuRoC's own ground-truth velocity (V1_03). Orientation is
smoothed the same way on sign-continuous quaternion components, renormalized. Angular velocity
and acceleration come from central differences of the smooth orientation (exact to O(h²)).
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from dataclasses import dataclass, field

import numpy as np
from scipy.interpolate import BSpline, make_smoothing_spline

from toa5g.estimators import quat_conj, quat_log, quat_mul, quat_normalize, quat_to_rot


@dataclass(frozen=True)
class Trajectory:
    """Stamped poses of the body frame B in W.

    Args:
        t: (N,) strictly increasing times [s] (relative to ``t0_ns``).
        p_WB: (N, 3) positions [m].
        q_WB: (N, 4) orientations, Hamilton wxyz (normalized on entry).
        v_WB: (N, 3) velocities in W [m/s], or None when the source has none.
        name: a label for reports.
        t0_ns: absolute time of t = 0 [ns] (dataset clock), used when writing files.
    """

    t: np.ndarray
    p_WB: np.ndarray
    q_WB: np.ndarray
    v_WB: np.ndarray | None = None
    name: str = "trajectory"
    t0_ns: int = 0

    def __post_init__(self) -> None:
        t = np.asarray(self.t, float)
        n = len(t)
        if t.ndim != 1 or n < 2:
            raise ValueError(f"Trajectory {self.name!r}: t must be 1-D with at least 2 stamps, got shape {t.shape}")
        if not np.all(np.diff(t) > 0):
            k = int(np.argmin(np.diff(t)))
            raise ValueError(f"Trajectory {self.name!r}: stamps must increase strictly; t[{k + 1}]={t[k + 1]} "
                             f"s follows t[{k}]={t[k]} s")
        arrays = {"p_WB": (self.p_WB, 3), "q_WB": (self.q_WB, 4), "v_WB": (self.v_WB, 3)}
        for key, (value, dim) in arrays.items():
            if value is None:
                continue
            a = np.asarray(value, float)
            if a.shape != (n, dim):
                raise ValueError(f"Trajectory {self.name!r}: {key} must have shape ({n}, {dim}), got {a.shape}")
            if not np.all(np.isfinite(a)):
                raise ValueError(f"Trajectory {self.name!r}: {key} has NaN or inf values")
            if key == "q_WB":
                norms = np.linalg.norm(a, axis=1)
                if np.any(np.abs(norms - 1.0) > 0.01):
                    k = int(np.argmax(np.abs(norms - 1.0)))
                    raise ValueError(f"Trajectory {self.name!r}: q_WB[{k}] has norm {norms[k]:.4f}; expected "
                                     "unit quaternions (w x y z)")
                a = quat_normalize(a)
            object.__setattr__(self, key, a)
        object.__setattr__(self, "t", t)

    def __len__(self) -> int:
        return len(self.t)

    @property
    def duration_s(self) -> float:
        return float(self.t[-1] - self.t[0])

    @property
    def path_length_m(self) -> float:
        return float(np.sum(np.linalg.norm(np.diff(self.p_WB, axis=0), axis=1)))


@dataclass(frozen=True)
class Kinematics:
    """The full rigid-body state at a stack of times (all (N, ·) arrays).

    Attributes: t [s]; p_WB [m]; v_WB, a_WB in W [m/s, m/s²]; q_WB (wxyz); R_WB (N, 3, 3);
    w_WB_B [rad/s] and alpha_WB_B [rad/s²] expressed in B.
    """

    t: np.ndarray
    p_WB: np.ndarray
    v_WB: np.ndarray
    a_WB: np.ndarray
    q_WB: np.ndarray
    R_WB: np.ndarray = field(repr=False)
    w_WB_B: np.ndarray = field(repr=False)
    alpha_WB_B: np.ndarray = field(repr=False)


class Motion(ABC):
    """A smooth motion of B in W over ``[t_start, t_end]``."""

    name: str
    t_start: float
    t_end: float
    _h: float = 1e-4  # central-difference step for ω and α [s]

    @abstractmethod
    def position(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """p_WB, v_WB, a_WB at times t, each (N, 3)."""

    @abstractmethod
    def orientation(self, t: np.ndarray) -> np.ndarray:
        """q_WB (N, 4), wxyz, sign-continuous in t."""

    def angular_velocity(self, t: np.ndarray) -> np.ndarray:
        """w_WB_B (N, 3): Log(q(t−h)* ⊗ q(t+h)) / 2h."""
        h = self._h
        return quat_log(quat_mul(quat_conj(self.orientation(t - h)), self.orientation(t + h))) / (2 * h)

    def evaluate(self, t: np.ndarray | float) -> Kinematics:
        """Every kinematic quantity at times t [s] (a scalar or an (N,) array)."""
        t = np.atleast_1d(np.asarray(t, float))
        p, v, a = self.position(t)
        q = self.orientation(t)
        h = self._h
        alpha = (self.angular_velocity(t + h) - self.angular_velocity(t - h)) / (2 * h)
        return Kinematics(t, p, v, a, q, quat_to_rot(q), self.angular_velocity(t), alpha)

    def sample(self, rate_hz: float = 200.0) -> Trajectory:
        """The motion as a trajectory stamped at ``rate_hz`` over its interval."""
        t = self.t_start + np.arange(int(np.floor((self.t_end - self.t_start) * rate_hz)) + 1) / rate_hz
        k = self.evaluate(t)
        return Trajectory(t, k.p_WB, k.q_WB, k.v_WB, name=self.name)


def continuous_quaternions(q: np.ndarray) -> np.ndarray:
    """Flip signs so consecutive quaternions lie in the same hemisphere (q and −q are one rotation)."""
    q = np.array(q, float)
    flips = np.cumsum(np.sum(q[1:] * q[:-1], axis=1) < 0) % 2
    q[1:][flips == 1] *= -1.0
    return q


class SplineMotion(Motion):
    """A trajectory made smooth and differentiable with penalized cubic splines.

    Args:
        trajectory: the samples to fit.
        lam: smoothing penalty λ of ``make_smoothing_spline`` [s³]; larger is smoother.
    """

    def __init__(self, trajectory: Trajectory, lam: float = 1e-6) -> None:
        if not lam > 0:
            raise ValueError(f"lam must be > 0, got {lam!r}")
        self.name = trajectory.name
        self.trajectory = trajectory
        self.t_start, self.t_end = float(trajectory.t[0]), float(trajectory.t[-1])
        # one fit of the 7 columns (p, q): the same banded system, solved once for all of them; the same bits as
        # 7 fits of one column each, in an eighth of the time (the divided differences are computed once)
        fit = make_smoothing_spline(trajectory.t, np.hstack([trajectory.p_WB, continuous_quaternions(trajectory.q_WB)]),
                                    lam=lam)
        self._p = BSpline(fit.t, fit.c[:, :3], fit.k)
        self._v, self._a = self._p.derivative(), self._p.derivative(2)
        self._q = BSpline(fit.t, fit.c[:, 3:], fit.k)

    def position(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        t = np.clip(t, self.t_start, self.t_end)
        return self._p(t), self._v(t), self._a(t)

    def orientation(self, t: np.ndarray) -> np.ndarray:
        q = self._q(t)
        return q / np.linalg.norm(q, axis=1, keepdims=True)
